"""PIN-SLAM-style SLAM backend: neural point implicit map in PyTorch (see docs/slam-pin.md).

``make_pin_backend(config)`` is the factory that ``services.slam.backend.BACKENDS["pin"]``
calls; it needs torch (the ``torch`` extra) and picks CUDA when a GPU is present.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from services.slam.backend import SlamBackend
    from services.slam.config import SlamConfig


def make_pin_backend(config: "SlamConfig") -> "SlamBackend":
    """Build the PIN-style backend for ``config`` (its own settings are ``config.pin``, a
    ``services.slam.pin.config.PinConfig``). Raises ``BackendUnavailable`` when
    torch is missing, ``ConfigError`` on bad options."""
    try:
        import torch  # noqa: F401
    except ImportError as exc:
        from services.slam.backend import BackendUnavailable

        raise BackendUnavailable(f"backend 'pin' needs torch ({exc}); pip install '.[torch]'") from exc
    from services.slam.pin.backend import PinBackend

    return PinBackend(config)


__all__ = ["make_pin_backend"]
