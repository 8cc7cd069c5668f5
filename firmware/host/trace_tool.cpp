// Runs the whole firmware core on a simulated clock against a ToF trace, for the parity test with
// the Python port (tests/firmware/test_firmware_tof_gate.py): each stdin line is one millisecond's
// reading in 0.1 mm (65535 = none). A host says Hello at 0 ms and sends a Heartbeat every 50 ms.
// Each line prints "m0 m2 fault": the upper and lower motors (with no action running they carry
// only the pitch command, +p and -p) and the code of a Fault sent in that millisecond (0 if none).
#include <stdio.h>
#include <stdlib.h>
#include "../src/firmware.h"
#include "memory_hal.h"

using namespace proto;

int main() {
  MemoryHal h;
  fw::Firmware f(h);
  f.begin();
  h.tx.clear();
  char line[64];
  for (uint32_t ms = 0; fgets(line, sizeof line, stdin); ++ms) {
    if (ms == 0) {
      const uint8_t hello[5] = {kProtocolVersion, 1, 0, 0, 0};
      h.send(kHello, 0, hello, 5);
    } else if (ms % 50 == 0) {
      const uint8_t hb[4] = {0, 0, 0, 0};
      h.send(kHeartbeat, 0, hb, 4);
    }
    h.tof = (uint16_t)strtoul(line, 0, 10);
    h.t_us += 1000;
    f.poll();
    int fault = 0;
    for (const Packet& pk : h.drain())
      if (pk.type == kFault) fault = pk.body[4];
    printf("%d %d %d\n", h.last.m[0], h.last.m[2], fault);
  }
  return 0;
}
