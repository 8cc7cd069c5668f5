// The three motions on the two motor pairs (upper hub: motors 0 left, 1 right; lower hub:
// motors 2 left, 3 right). All values in permille of full command.
//   vertical traversal: every wheel the same way          (+ = up the stem, distal)
//   yaw around the stem: left and right wheels opposite    (+ = counter-clockwise from distal)
//   pitch: upper and lower hubs opposite                   (+ = body top away from the stem)
// The mix is its own inverse up to a factor 4, so a simulator can recover (v, y, p) from the
// four motor commands: that is what the emulator feeds SimRobot.step().
#pragma once
#include <stdint.h>

struct MotorCmd {
  int16_t m[4];
};

inline int16_t clamp_permille(int32_t v) { return (int16_t)(v > 1000 ? 1000 : (v < -1000 ? -1000 : v)); }

inline MotorCmd mix(int16_t vertical, int16_t yaw, int16_t pitch) {
  MotorCmd c;
  c.m[0] = clamp_permille((int32_t)vertical + yaw + pitch);
  c.m[1] = clamp_permille((int32_t)vertical - yaw + pitch);
  c.m[2] = clamp_permille((int32_t)vertical + yaw - pitch);
  c.m[3] = clamp_permille((int32_t)vertical - yaw - pitch);
  return c;
}
