"""The map replica (snapshot + deltas), map input, configuration errors and the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.errors import ConfigError
from services.planner.cli import main as cli_main
from services.planner.config import PlannerConfig
from services.planner.errors import PlannerInputError
from services.planner.mapinput import split_voxels

CLASSES = ["traversable", "obstacle"]


def test_map_classes_by_softmax_argmax_with_free_at_zero():
    keys = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0]])
    lo = np.array([[2.0, 1.0], [1.0, 2.0], [-1.0, -2.0], [1.0, 1.0], [0.5, -3.0]])
    trav, obs = split_voxels(keys, lo, CLASSES, 0.01)
    assert np.allclose(trav[:, 0], [0.005, 0.045]) and np.allclose(obs[:, 0], [0.015])
    with pytest.raises(PlannerInputError):
        split_voxels(keys, lo[:, :1], CLASSES, 0.01)
    with pytest.raises(PlannerInputError):
        split_voxels(keys, lo, ["a", "b"], 0.01)


@pytest.mark.parametrize("field, value", [("gamma", 2.0), ("epsilon", -1.0), ("heuristic", "magic"),
                                          ("delta_l_voxels", 0.0), ("engine", "gpu")])
def test_bad_settings_raise_config_error(field, value):
    cfg = PlannerConfig()
    setattr(cfg.search, field, value)
    with pytest.raises(ConfigError):
        cfg.validate()


def test_cli_plans_plots_and_round_trips_a_snapshot(tmp_path: Path, capsys):
    snap, png = tmp_path / "map.msgpack", tmp_path / "plan.png"
    rc = cli_main(["plan", "--plant", "bench_16mm", "--resolution", "0.004", "--start", "0", "-0.008", "0.05",
                   "--goal", "0", "0.008", "0.3", "--plot", str(png), "--save-snapshot", str(snap)])
    out = capsys.readouterr().out
    assert rc == 0 and "plan: found" in out and png.stat().st_size > 10_000 and snap.exists()
    rc = cli_main(["plan", "--snapshot", str(snap), "--start", "0", "-0.008", "0.05", "--goal", "0", "0.008", "0.3",
                   "--plot", "", "--json", "--set", "search.heuristic=graph"])
    data = json.loads(capsys.readouterr().out)
    assert rc == 0 and data["status"] == "found" and data["actions"] == len(data["primitives"]) > 0
    rc = cli_main(["plan", "--snapshot", str(snap), "--start", "0", "-0.008", "0.05", "--goal", "1", "1", "1",
                   "--plot", ""])
    assert rc == 1 and "unreachable" in capsys.readouterr().out


def test_cli_reports_bad_input_cleanly(tmp_path: Path):
    bad = tmp_path / "bad.msgpack"
    bad.write_bytes(b"not a snapshot")
    proc = subprocess.run([sys.executable, "-m", "services.planner.cli", "plan", "--snapshot", str(bad),
                           "--start", "0", "0", "0", "--goal", "0", "0", "1", "--plot", ""],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "stembot plan:" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("field, value", [("approach_max_m", -0.1), ("approach_radius_m", 0.0)])
def test_bad_approach_settings_raise_config_error(field, value):
    cfg = PlannerConfig()
    setattr(cfg.horizon, field, value)
    with pytest.raises(ConfigError, match="approach"):
        cfg.validate()


def test_every_config_section_checks_itself_on_the_common_base():
    from common.config import ConfigSection, load_config

    cfg = PlannerConfig()
    for name in ("manifold", "search", "camera", "visibility", "horizon", "explore", "inspect"):
        assert isinstance(getattr(cfg, name), ConfigSection), name
    with pytest.raises(ConfigError, match=r"visibility\.max_view_m"):
        load_config(PlannerConfig, overrides={"visibility.max_view_m": -1.0}, env={})
    with pytest.raises(ConfigError, match=r"inspect\."):
        load_config(PlannerConfig, overrides={"inspect.min_pixels": 0.0}, env={})


def test_the_camera_view_is_the_robots_mount_and_the_d405():
    """The planner's camera in its state frame (x = b, y = n x b, z = n) is the body's mount
    (``common.robot_geometry``, body x = n, y = b x n, z = b) re-expressed, and its view is the D405's."""
    from common import d405
    from common.robot_geometry import default_T_body_camera
    from services.planner.frames import state_camera

    cam = PlannerConfig().camera
    T_state_body = np.eye(4)
    T_state_body[:3, :3] = [[0, 0, 1], [0, -1, 0], [1, 0, 0]]
    assert np.allclose(state_camera(cam), T_state_body @ default_T_body_camera(), atol=1e-12)
    assert (cam.hfov_deg, cam.vfov_deg, cam.near, cam.far) == (d405.HFOV_DEG, d405.VFOV_DEG, d405.NEAR_M, d405.FAR_M)


def test_the_planners_replica_mends_a_gap_with_a_snapshot():
    from common.map_replica import APPLIED, GAP, MapReplica
    from common.messages import MapDelta, MapSnapshot

    def delta(seq, keys, lo, full=False):
        return MapDelta(epoch=1, seq=seq, stamp_ns=1, resolution=0.01, classes=CLASSES, keys=np.array(keys, np.int32),
                        logodds=np.array(lo, np.float32), full=full)

    rep = MapReplica()
    assert rep.apply_delta(delta(0, [[0, 0, 0]], [[2.0, -1.0]], full=True)) == APPLIED
    assert rep.apply_delta(delta(2, [[1, 0, 0]], [[-1.0, 3.0]])) == GAP and rep.needs_resync
    snap = MapSnapshot(epoch=1, seq=1, stamp_ns=1, resolution=0.01, classes=CLASSES, keys=np.array([[0, 0, 0], [0, 1, 0]], np.int32),
                       logodds=np.array([[2.0, -1.0], [1.0, -1.0]], np.float32))
    assert rep.apply_snapshot(snap) == APPLIED and not rep.needs_resync and rep.seq == 2
    assert np.allclose(rep.centroids("traversable"), [[0.005, 0.005, 0.005], [0.005, 0.015, 0.005]])
    assert np.allclose(rep.centroids("obstacle"), [[0.015, 0.005, 0.005]])
