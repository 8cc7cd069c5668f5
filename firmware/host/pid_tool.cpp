// Reads "setpoint_mm measured_mm" lines, prints the PID output of each: lets the Python port of
// the controller (sim/firmware_emulator.py) be checked against this one number by number.
// The first line may be "G kp ki kd" to set the gains.
#include <stdio.h>
#include "../src/pid.h"

int main() {
  Pid pid;
  char line[128];
  while (fgets(line, sizeof line, stdin)) {
    float a, b, c;
    if (line[0] == 'G' && sscanf(line + 1, "%f %f %f", &a, &b, &c) == 3) {
      PidGains g = {a, b, c};
      pid.set_gains(g);
    } else if (sscanf(line, "%f %f", &a, &b) == 2) {
      float out = pid.update(a, b);
      printf("%.6f %.6f %d\n", out, pid.integral(), pid.saturated() ? 1 : 0);
    }
  }
  return 0;
}
