"""The four-motor mix of ``firmware/src/motion.h``, written once for the bridge (which reads the
Nano's motor outputs back as motion) and the Nano emulator (which drives the simulated robot).

Motors are upper-left, upper-right, lower-left, lower-right, in permille of full command. Yaw
spins the two left motors against the two right ones, pitch the upper pair against the lower.
"""

from __future__ import annotations


def _clamp_pm(v: int) -> int:
    return 1000 if v > 1000 else (-1000 if v < -1000 else v)


def mix(vertical: int, yaw: int, pitch: int) -> tuple[int, int, int, int]:
    """Permille commands of the four motors (UL, UR, LL, LR), each clamped to +-1000 as the C++."""
    return (_clamp_pm(vertical + yaw + pitch), _clamp_pm(vertical - yaw + pitch),
            _clamp_pm(vertical + yaw - pitch), _clamp_pm(vertical - yaw - pitch))


def unmix(m0: int, m1: int, m2: int, m3: int) -> tuple[float, float, float]:
    """Four motor permilles -> (vertical, yaw, pitch) in [-1, 1]: the inverse of ``mix`` when no
    motor saturates (the ``SimRobot.step`` arguments)."""
    return ((m0 + m1 + m2 + m3) / 4000.0, (m0 - m1 + m2 - m3) / 4000.0, (m0 + m1 - m2 - m3) / 4000.0)
