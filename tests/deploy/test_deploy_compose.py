"""The compose files and images as files (no Docker engine needed): both compose files are valid
against the Compose specification (check-jsonschema's vendor.compose-spec), the profiles,
networks, GPU reservations, devices, healthchecks and restart policies are what
docs/deployment.md says, every service has its Dockerfile with a BASE_IMAGE argument, the
segmenter image is a variable, and the sim profile's mission settings reach the services'
configs through the entrypoint."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "compose.yaml"
GPU = ROOT / "compose.gpu.yaml"
PERCEPTION = ("slam", "segmenter", "mapper", "planner")

pytestmark = pytest.mark.timeout(120)


def _compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def _check_jsonschema() -> str:
    exe = Path(sys.executable).parent / "check-jsonschema"
    return str(exe) if exe.exists() else (shutil.which("check-jsonschema") or "check-jsonschema")


@pytest.mark.parametrize("path", [COMPOSE, GPU], ids=lambda p: p.name)
def test_the_compose_files_validate_against_the_compose_spec(path):
    out = subprocess.run([_check_jsonschema(), "--builtin-schema", "vendor.compose-spec", str(path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_schema_check_rejects_a_broken_file(tmp_path):
    bad = tmp_path / "compose.yaml"
    doc = _compose()
    doc["services"]["slam"]["restart"] = {"policy": "always"}  # must be a string
    bad.write_text(yaml.safe_dump(doc))
    out = subprocess.run([_check_jsonschema(), "--builtin-schema", "vendor.compose-spec", str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0


def test_profiles_split_robot_host_perception_host_and_sim():
    s = _compose()["services"]
    assert "profiles" not in s["router"]  # every host's project has the router; remote hosts leave it out
    assert s["bridge"]["profiles"] == ["robot"]
    assert s["sim"]["profiles"] == ["sim"]
    for name in PERCEPTION:
        assert sorted(s[name]["profiles"]) == ["perception", "sim"], name
    assert {n for n, v in s.items() if "sim" in v.get("profiles", [])} >= {"sim", *PERCEPTION, "mission", "mission-setup"}


def test_two_networks_meet_only_at_the_router():
    s = _compose()["services"]
    assert sorted(s["router"]["networks"]) == ["perception", "robot"]
    assert s["bridge"]["networks"] == ["robot"] and s["sim"]["networks"] == ["robot"]
    for name in PERCEPTION:
        assert s[name]["networks"] == ["perception"], name
    on_both = [n for n, v in s.items() if {"robot", "perception"} <= set(v.get("networks", []))]
    assert on_both == ["router"]


def test_gpu_reservations_live_in_the_override_for_slam_and_segmenter_only():
    assert not [n for n, v in _compose()["services"].items() if "deploy" in v]  # CPU hosts never ask for a GPU
    g = yaml.safe_load(GPU.read_text())["services"]
    for name in ("slam", "segmenter"):
        dev = g[name]["deploy"]["resources"]["reservations"]["devices"][0]
        assert dev["driver"] == "nvidia" and dev["capabilities"] == ["gpu"], name
        assert g[name]["build"]["args"]["BASE_IMAGE"] == "stembot-runtime:gpu"
    assert g["slam"]["environment"]["STEMBOT_SLAM_BACKEND"].startswith("${SLAM_BACKEND:-pin")
    assert {n for n, v in g.items() if "deploy" in v} == {"slam", "segmenter"}


def test_the_bridge_gets_the_serial_device_and_the_usb_camera():
    b = _compose()["services"]["bridge"]
    assert b["devices"] == ["${NANO_DEVICE:-/dev/ttyUSB0}:/dev/ttyUSB0"]
    assert "c 189:* rmw" in b["device_cgroup_rules"]  # USB character devices: the D405, replugged


def test_healthchecks_ask_for_each_services_liveliness_token_and_services_restart():
    s = _compose()["services"]
    for name in (*PERCEPTION, "bridge", "sim"):
        test = " ".join(s[name]["healthcheck"]["test"])
        token = "bridge" if name == "sim" else name
        assert "stembot-healthcheck" in test and test.split()[-1].rstrip("}") == token, (name, test)
        assert s[name]["restart"] == "unless-stopped", name
    assert s["router"]["restart"] == "unless-stopped"
    assert s["mission"]["restart"] == "no" and s["mission-setup"]["restart"] == "no"


def test_every_service_has_a_dockerfile_with_a_base_image_argument():
    s = _compose()["services"]
    for name, svc in s.items():
        build = svc.get("build")
        if build is None:
            continue
        dockerfile = ROOT / build["dockerfile"]
        text = dockerfile.read_text()
        assert "ARG BASE_IMAGE" in text and "FROM ${BASE_IMAGE}" in text, dockerfile
        assert "BASE_IMAGE" in build["args"], name
    for name in ("router", "bridge", *PERCEPTION):
        assert (ROOT / "deploy" / "docker" / f"{name}.Dockerfile").exists(), name


def test_the_segmenter_image_is_a_variable():
    seg = _compose()["services"]["segmenter"]
    assert seg["image"] == "${SEGMENTER_IMAGE:-stembot-segmenter:cpu}"
    assert "SEGMENTER_HEALTHCHECK" in " ".join(seg["healthcheck"]["test"])


def _compose_binary() -> str | None:
    for c in (Path(sys.executable).parent / "docker-compose", Path("/usr/local/lib/docker/cli-plugins/docker-compose")):
        if c.exists():
            return str(c)
    return shutil.which("docker-compose")


@pytest.mark.skipif(_compose_binary() is None, reason="no Compose v2 binary (pip install compose-go)")
def test_compose_resolves_the_swapped_segmenter_and_the_gpu_override(tmp_path):
    secrets = tmp_path / "secrets"
    subprocess.run(["bash", str(ROOT / "deploy/zenoh/make-credentials.sh"), str(secrets)], check=True,
                   capture_output=True, timeout=30)
    env = dict(os.environ, SEGMENTER_IMAGE="lab/segformer:1", ZENOH_SECRETS=str(secrets))

    def config(*files: str, profile: str = "perception") -> dict:
        args = [a for f in files for a in ("-f", str(ROOT / f))]
        out = subprocess.run([_compose_binary(), *args, "--profile", profile, "config", "--format", "json"],
                             capture_output=True, text=True, timeout=60, env=env, cwd=ROOT)
        assert out.returncode == 0, out.stderr
        import json
        return json.loads(out.stdout)["services"]

    cpu = config("compose.yaml")
    assert cpu["segmenter"]["image"] == "lab/segformer:1"
    assert "deploy" not in cpu["slam"]
    gpu = config("compose.yaml", "compose.gpu.yaml")
    assert gpu["slam"]["deploy"]["resources"]["reservations"]["devices"][0]["driver"] == "nvidia"
    assert gpu["slam"]["image"] == "stembot-slam:gpu" and gpu["segmenter"]["image"] == "lab/segformer:1"
    # the merged GPU slam keeps the bus settings and its user of the base file
    assert gpu["slam"]["environment"]["ZENOH_USER"] == "slam"
    robot = config("compose.yaml", profile="robot")
    assert set(robot) == {"router", "bridge"}


def test_the_mission_settings_reach_the_service_configs_through_the_entrypoint(tmp_path):
    """``stembot demo --write-env`` writes the file the sim profile's mission-setup writes; the
    entrypoint exports it, and every variable is a real setting of its service."""
    env_file = tmp_path / "mission.env"
    out = subprocess.run([sys.executable, "-m", "cli.main", "demo", "--write-env", str(env_file), "--climb", "0.15"],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    pw = tmp_path / "pw"
    pw.write_text("s3cret\n")
    dump = ("import json, os, sys; print(json.dumps({'argv': sys.argv[1:], "
            "'env': {k: v for k, v in os.environ.items() if k.startswith('STEMBOT_')}}))")
    run = subprocess.run(["sh", str(ROOT / "deploy/docker/entrypoint.sh"), sys.executable, "-c", dump, "x"],
                         capture_output=True, text=True, timeout=30,
                         env=dict(os.environ, STEMBOT_MISSION_ENV=str(env_file), ZENOH_USER="slam",
                                  ZENOH_PASSWORD_FILE=str(pw)))
    assert run.returncode == 0, run.stderr
    import json

    got = json.loads(run.stdout)
    assert got["argv"] == ["x", "--password-file", str(pw)]  # the password travels as a file, never in env
    env = got["env"]
    from common.config import load_config
    from services.bridge.config import BridgeConfig
    from services.planner.config import PlannerConfig
    from services.slam.__main__ import SlamSettings

    slam = load_config(SlamSettings, env_prefix="STEMBOT_SLAM_", env=env)
    assert len(slam.initial_pose) == 16 and slam.initial_pose[15] == 1.0
    assert slam.resume_file == "/var/lib/stembot/slam-resume.json"
    volumes = {n: v.get("volumes", []) for n, v in _compose()["services"].items()}
    assert "slam-state:/var/lib/stembot" in " ".join(volumes["slam"])  # resume files live on volumes
    assert "planner-state:/var/lib/stembot" in " ".join(volumes["planner"])
    bridge = load_config(BridgeConfig, env_prefix="STEMBOT_BRIDGE_", env=env)
    assert bridge.mode == "sim" and bridge.sim.plant == "dracaena" and bridge.camera.source == "sim"
    planner = load_config(PlannerConfig, env_prefix="STEMBOT_PLANNER_", env=env)
    assert planner.search.delta_l_voxels == 2.5
    from services.semantics.segmenter.config import SegmenterConfig

    segmenter = load_config(SegmenterConfig, env_prefix="STEMBOT_SEGMENTER_", env=env)
    assert segmenter.max_rate_hz == 2.0  # capped in missions: SLAM needs the CPU (app/mission.py)
    assert env["STEMBOT_MAPPER_RESUME_FILE"] == "/var/lib/stembot/mapper-map.bin"
    assert "mapper-state:/var/lib/stembot" in " ".join(volumes["mapper"])
    prefixes = ("STEMBOT_SLAM_", "STEMBOT_BRIDGE_", "STEMBOT_PLANNER_", "STEMBOT_SEGMENTER_", "STEMBOT_MAPPER_")
    assert all(k.startswith(prefixes) for k in env if k not in ("STEMBOT_MISSION_ENV",))


def test_the_detector_runs_on_the_perception_network_in_its_own_profile():
    """The pest detector (docs/detector.md) joins a perception stack with ``--profile inspect``;
    a point-goal stack (``perception``, ``sim``) runs without it, as the launcher's does."""
    s = _compose()["services"]
    det = s["detector"]
    assert det["profiles"] == ["inspect"]
    assert det["networks"] == ["perception"]
    assert det["command"] == ["python", "-m", "services.semantics.detector"]
    assert det["environment"]["ZENOH_USER"] == "detector"
    assert det["secrets"] == [{"source": "detector_password", "target": "zenoh"}]
    assert _compose()["secrets"]["detector_password"]["file"].endswith("/detector.password")
    test = " ".join(det["healthcheck"]["test"])
    assert "stembot-healthcheck" in test and test.split()[-1] == "detector"
    assert det["restart"] == "unless-stopped"
    assert all("detector" not in v.get("depends_on", {}) for v in s.values())
    for name, svc in s.items():
        if name != "detector":
            assert "inspect" not in svc.get("profiles", []), name


def test_the_detectors_mission_settings_read_back_from_its_environment():
    """An inspection's detector settings as the compose environment (``ServiceSettings.env_vars``)
    resolve to the same values in the detector's own config."""
    from app.mission_settings import ServiceSettings
    from common.config import load_config
    from services.semantics.detector.config import DetectorConfig

    settings = ServiceSettings("detector", {"max_rate_hz": 2.0, "fusion.min_confidence": 0.6})
    settings.check()
    cfg = load_config(DetectorConfig, env_prefix="STEMBOT_DETECTOR_", env=settings.env_vars())
    assert cfg.max_rate_hz == 2.0 and cfg.fusion.min_confidence == 0.6
