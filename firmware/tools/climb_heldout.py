"""Closed-loop climbs of 30 cm on the held-out crop scenes (docs/held-out.md): the Python firmware
core on a simulated 1 ms clock drives ``SimRobot`` (its ToF scene: the plant with its supports), with
the ToF plausibility gate on and off, so the gate is judged on scenes it was not designed on.
Run from the repository root: ``.venv/bin/python firmware/tools/climb_heldout.py``."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from services.bridge import protocol as P
from sim.firmware_clock import Run
from sim.firmware_emulator import FirmwareParams
from sim.robot import SimRobot
from sim.scene import make_scene
from sim.splits import scenes
from services.bridge import protocol as P
from common.motor_mix import unmix

def climb(plant, seed, gate):
    robot = SimRobot(plant, start=(0, 0.04, 0.0), seed=seed, scene=make_scene(plant, background=None))
    run = Run(FirmwareParams(tof_jump_01mm=gate))
    ms, aid, lost_ms, maxp = 0, 1, None, 0.0
    def tick(n):
        nonlocal ms, lost_ms, maxp
        for _ in range(n):
            d = robot.tof_distance_m()
            v = P.TOF_INVALID if d is None else int(round(d * P.TOF_UNITS_PER_M))
            run.step(v); robot.step(0.001, *unmix(*run.hal.m)); ms += 1
            maxp = max(maxp, robot.pitch)
            if not robot.contact and lost_ms is None: lost_ms = ms
    tick(1000)
    # 30 cm: 40 UP steps of 7.5 mm (600 permille, 833 ms), a quarter turn left/right every 8 steps
    for i in range(40):
        if i % 8 == 4:
            for prim in (3, 4):
                run.core.feed(P.encode(P.ActionCmd(aid, prim, 1000, 1260), 0)); aid += 1; tick(1400)
        run.core.feed(P.encode(P.ActionCmd(aid, 1, 600, 833), 0)); aid += 1; tick(900)
    nf = sum(1 for f in run.faults if f[1] == P.FaultCode.TOF_IMPLAUSIBLE)
    return robot.s - 0.04, lost_ms, maxp, nf, robot.stall_reason

print("| scene | gate | climbed mm | contact lost at s | max pitch rad | TOF_IMPLAUSIBLE faults |")
print("|---|---|---|---|---|---|")
for spec in scenes("held_out"):
    plant = spec.make_plant()
    for gate, name in ((40, "on"), (60000, "off")):
        up, lost, maxp, nf, why = climb(plant, spec.seed, gate)
        print(f"| {spec.name} | {name} | {up*1000:.0f} | {'-' if lost is None else f'{lost/1000:.1f}'} | {maxp:.3f} | {nf} |{' ' + why if why else ''}", flush=True)
