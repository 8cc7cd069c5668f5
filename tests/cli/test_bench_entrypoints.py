"""Every bench runs both as ``python bench/<x>.py`` and as ``python -m bench.<x>``, and none
shadows a package of the repository when its folder is first on ``sys.path`` (a file run)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCHES = sorted(p.stem for p in (ROOT / "bench").glob("*.py") if not p.stem.startswith("_"))
PACKAGES = sorted(p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file())


def test_no_bench_is_named_like_a_package_of_the_repository():
    assert "sim" in PACKAGES and "common" in PACKAGES
    assert not set(BENCHES) & set(PACKAGES)


def test_with_the_bench_folder_first_on_the_path_the_packages_are_the_repositorys():
    code = ("import importlib, sys; sys.path.insert(0, 'bench'); "
            f"mods = [importlib.import_module(n) for n in {PACKAGES!r}]; "
            "print('\\n'.join(m.__file__ for m in mods))")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert [Path(f) for f in p.stdout.split()] == [ROOT / n / "__init__.py" for n in PACKAGES], p.stdout


@pytest.mark.parametrize("bench", BENCHES)
def test_bench_runs_as_a_file_and_as_a_module(bench):
    for argv in ([f"bench/{bench}.py", "--help"], ["-m", f"bench.{bench}", "--help"]):
        p = subprocess.run([sys.executable, *argv], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert p.returncode == 0 and "usage:" in p.stdout, (argv, p.stderr[-2000:])
