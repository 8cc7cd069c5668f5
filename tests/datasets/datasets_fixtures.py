"""Fixtures and helpers of the offline-processing tests, imported by name (like slam_fixtures):
no conftest.py here, so the other folders' ``from conftest import ...`` stay unambiguous."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
LIVINGROOM = REPO.parent / "shared" / "datasets" / "livingroom1_clean_micro"
LIVINGROOM_K = "525,525,319.5,239.5"  # PrimeSense (shared/datasets/README.md)


@pytest.fixture(scope="session")
def sim_folder_master(tmp_path_factory) -> Path:
    """Six frames of the climb up olea, 424x240, exported as a data-set folder (+ cloud.ply)."""
    from sim.export import export_ground_truth, write_tum_rgbd
    from sim.plants import make_plant
    from sim.sequence import climb_sequence

    out = tmp_path_factory.mktemp("olea_tum")
    plant = make_plant("olea", 0)
    write_tum_rgbd(out, climb_sequence(plant, 6, 424, 240, 0))
    export_ground_truth(plant, out, n_points=60_000)
    return out


@pytest.fixture
def sim_folder(sim_folder_master, tmp_path) -> Path:
    """A private copy, so a test may damage it."""
    dst = tmp_path / "olea_tum"
    shutil.copytree(sim_folder_master, dst)
    return dst


def livingroom_or_skip() -> Path:
    if not (LIVINGROOM / "depth").is_dir():
        pytest.skip(f"external sequence not found at {LIVINGROOM} (only on the project's machines; "
                    "see shared/datasets/README.md)")
    return LIVINGROOM


def stembot(capsys, *argv: str) -> tuple[int, str, str]:
    """Run ``stembot ARGV`` in this process; (exit code, stdout, stderr)."""
    from cli.main import main

    capsys.readouterr()
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err
