"""Where the backend's tensors live: CUDA when there is a GPU, else the CPU.

On the CPU the backend works on small tensors (a few thousand queries times 27 candidate
voxels): splitting each op over threads costs more than it saves, and on a loaded 2-core
machine torch's default intra-op threads made every op 10-40x slower (measured: a 83k-element
bitwise op, 0.1 ms on one thread, 3.5 ms on two). ``cpu_threads`` therefore defaults to 1;
``torch.set_num_threads`` is process-wide, so the service process sets it once.
"""

from __future__ import annotations

import torch

from services.slam.backend import BackendUnavailable


def pick_device(spec: str = "auto", cpu_threads: int | None = 1) -> torch.device:
    """``auto``: CUDA if ``torch.cuda.is_available()``, else CPU. Raises ``BackendUnavailable``
    when CUDA is asked for and absent."""
    if spec == "auto":
        device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    else:
        try:
            device = torch.device(spec)
        except (RuntimeError, TypeError) as exc:
            raise BackendUnavailable(f"bad torch device {spec!r}: {exc}") from None
        if device.type == "cuda" and not torch.cuda.is_available():
            raise BackendUnavailable(f"device {spec!r} asked for, but torch sees no CUDA GPU")
    if device.type == "cpu" and cpu_threads:
        torch.set_num_threads(int(cpu_threads))
    return device
