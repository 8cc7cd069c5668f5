"""The model backend loads a detector from a local file and refuses clearly without it; the
registry builds the configured backend; the service turns a refusal into a config error."""

from __future__ import annotations

import json

import numpy as np
import pytest

from common.errors import ConfigError
from common.messages import Intrinsics
from services.semantics.detector.base import DetectorError
from services.semantics.detector.blob import BlobDetector
from services.semantics.detector.config import DetectorBackendConfig, DetectorConfig, ModelConfig
from services.semantics.detector.model import load_model
from services.semantics.detector.node import build
from services.semantics.detector.registry import BACKENDS, make_detector

K = Intrinsics(100.0, 100.0, 32.0, 24.0, 64, 48)
pytestmark = pytest.mark.filterwarnings("ignore::FutureWarning")  # torch.jit is deprecated, still the format


def test_without_a_path_it_says_what_it_needs():
    with pytest.raises(DetectorError, match="model.path"):
        load_model(ModelConfig())


def test_without_the_file_it_names_the_missing_file(tmp_path):
    missing = tmp_path / "pests.pt"
    with pytest.raises(DetectorError, match=str(missing)):
        make_detector(DetectorBackendConfig(backend="model", model=ModelConfig(path=str(missing), classes=("aphid",))))


def test_without_class_names_it_asks_for_them(tmp_path):
    f = tmp_path / "pests.pt"
    f.write_bytes(b"not a model")
    with pytest.raises(DetectorError, match="classes"):
        load_model(ModelConfig(path=str(f)))
    (tmp_path / "pests.pt.classes.json").write_text("{}")
    with pytest.raises(DetectorError, match="list"):
        load_model(ModelConfig(path=str(f)))


def test_a_file_that_is_not_torchscript_is_refused(tmp_path):
    pytest.importorskip("torch")
    f = tmp_path / "pests.pt"
    f.write_bytes(b"not a model")
    with pytest.raises(DetectorError, match="TorchScript"):
        load_model(ModelConfig(path=str(f), classes=("aphid",)))


def test_the_service_exits_with_a_config_error_when_the_backend_cannot_start(tmp_path):
    cfg = DetectorConfig(detector=DetectorBackendConfig(backend="model", model=ModelConfig(path=str(tmp_path / "x.pt"))))
    with pytest.raises(ConfigError, match="no model file"):
        build(None, cfg)  # refused before the bus is touched


def test_the_registry_builds_the_default_and_knows_its_backends():
    assert set(BACKENDS) == {"blob", "model"}
    assert isinstance(make_detector(), BlobDetector)
    with pytest.raises(DetectorError, match="unknown"):
        make_detector(DetectorBackendConfig(backend="yolo"))
    with pytest.raises(ConfigError):
        DetectorBackendConfig(backend="yolo").validate()


def _script(tmp_path, rows, name="m.pt"):
    torch = pytest.importorskip("torch")

    class Fixed(torch.nn.Module):
        def __init__(self, out):
            super().__init__()
            self.register_buffer("out", out)

        def forward(self, x):
            return self.out * (x.mean() * 0 + 1)

    path = tmp_path / name
    torch.jit.save(torch.jit.script(Fixed(torch.tensor(rows, dtype=torch.float32))), str(path))
    return path


def test_a_torchscript_model_from_a_local_file_gives_contract_detections(tmp_path):
    path = _script(tmp_path, [[10.0, 8.0, 20.0, 14.0, 0.9, 1.0], [-5.0, 40.0, 30.0, 60.0, 0.8, 0.0],
                              [1.0, 1.0, 2.0, 2.0, 0.1, 0.0]])
    (tmp_path / "m.pt.classes.json").write_text(json.dumps(["aphid", "beetle"]))
    det = make_detector(DetectorBackendConfig(backend="model", model=ModelConfig(path=str(path), min_score=0.5)))
    assert det.classes == ("aphid", "beetle")
    rgb = np.zeros((48, 64, 3), np.uint8)
    depth = np.full((48, 64), 0.2, np.float32)
    found = det.detect(rgb, depth, K)
    assert [d.label for d in found] == ["beetle", "aphid"]  # the 0.1 row is under min_score
    assert found[0].box == (10.0, 8.0, 20.0, 14.0) and found[0].depth_m == pytest.approx(0.2)
    assert found[1].box == (0.0, 40.0, 30.0, 48.0)  # clipped to the image
    assert found[0].size_m == pytest.approx(10 * 0.2 / 100)
    for d in found:
        d.message().encode()


def test_a_model_that_breaks_the_contract_is_refused(tmp_path):
    path = _script(tmp_path, [[10.0, 8.0, 20.0, 14.0, 0.9]])
    det = load_model(ModelConfig(path=str(path), classes=("aphid",)))
    with pytest.raises(DetectorError, match="Nx6"):
        det.detect(np.zeros((48, 64, 3), np.uint8), None, K)
    path = _script(tmp_path, [[10.0, 8.0, 20.0, 14.0, 0.9, 3.0]], "m2.pt")
    det = load_model(ModelConfig(path=str(path), classes=("aphid",)))
    with pytest.raises(DetectorError, match="class index 3"):
        det.detect(np.zeros((48, 64, 3), np.uint8), None, K)


def test_the_service_process_refuses_a_model_backend_without_its_file_before_any_bus(tmp_path, procs):
    for extra, said in (([], "model.path"), (["--set", f"detector.model.path={tmp_path / 'none.pt'}"], "no model file")):
        run = procs.run("--backend", "model", "-e", "tcp/127.0.0.1:1", *extra, timeout=60,
                        module="services.semantics.detector")
        assert run.returncode == 2 and said in run.stderr + run.stdout
