// Runs the whole firmware core on a simulated clock against a ToF trace, for the parity test with
// the Python port (tests/firmware/test_firmware_tof_gate.py): each stdin line is one millisecond's
// reading in 0.1 mm (65535 = none). A host says Hello at 0 ms and sends a Heartbeat every 50 ms.
// Each line prints "m0 m2 fault": the upper and lower motors (with no action running they carry
// only the pitch command, +p and -p) and the code of a Fault sent in that millisecond (0 if none).
#include <stdio.h>
#include <stdlib.h>
#include <vector>
#include "../src/firmware.h"

using namespace proto;

class TraceHal : public Hal {
 public:
  uint32_t t_us = 0;
  uint16_t tof = kTofInvalid;
  std::vector<uint8_t> rx, tx;
  size_t rx_pos = 0;
  MotorCmd last = {{0, 0, 0, 0}};
  uint32_t millis() override { return t_us / 1000; }
  uint32_t micros() override { return t_us; }
  int serial_read() override { return rx_pos < rx.size() ? rx[rx_pos++] : -1; }
  void serial_write(const uint8_t* d, size_t n) override { tx.insert(tx.end(), d, d + n); }
  uint16_t tof_read_01mm() override { return tof; }
  void motors(const MotorCmd& c) override { last = c; }
  uint32_t boot_id() override { return 1; }
  void send(uint8_t type, const uint8_t* body, uint8_t len) {
    uint8_t f[kMaxFrame + 2];
    size_t n = encode_frame(type, 0, body, len, f);
    rx.insert(rx.end(), f, f + n);
  }
};

int main() {
  TraceHal h;
  fw::Firmware f(h);
  f.begin();
  Parser parser;
  Packet pk;
  h.tx.clear();
  char line[64];
  for (uint32_t ms = 0; fgets(line, sizeof line, stdin); ++ms) {
    if (ms == 0) {
      const uint8_t hello[5] = {kProtocolVersion, 1, 0, 0, 0};
      h.send(kHello, hello, 5);
    } else if (ms % 50 == 0) {
      const uint8_t hb[4] = {0, 0, 0, 0};
      h.send(kHeartbeat, hb, 4);
    }
    h.tof = (uint16_t)strtoul(line, 0, 10);
    h.t_us += 1000;
    f.poll();
    int fault = 0;
    for (uint8_t b : h.tx)
      if (parser.feed(b, pk) && pk.type == kFault) fault = pk.body[4];
    h.tx.clear();
    printf("%d %d %d\n", h.last.m[0], h.last.m[2], fault);
  }
  return 0;
}
