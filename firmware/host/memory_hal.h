// A Hal on a simulated clock with in-memory serial, for running the firmware core off the chip:
// the unit tests (tests/test_main.cpp) and the ToF trace tool (host/trace_tool.cpp) share it, so
// both drive the core through the same clock, serial and motor model.
#pragma once
#include <stdint.h>
#include <vector>
#include "../src/hal.h"
#include "../src/protocol.h"

class MemoryHal : public Hal {
 public:
  uint32_t t_us = 0;                // the clock; the caller advances it
  uint16_t tof = proto::kTofInvalid;  // the ToF reading, 0.1 mm
  uint32_t boot = 1;                // what boot_id() returns
  std::vector<uint8_t> rx, tx;      // bytes to the firmware (read from rx_pos on), bytes from it
  size_t rx_pos = 0;
  MotorCmd last = {{0, 0, 0, 0}};   // the latest motor command
  uint32_t millis() override { return t_us / 1000; }
  uint32_t micros() override { return t_us; }
  int serial_read() override { return rx_pos < rx.size() ? rx[rx_pos++] : -1; }
  void serial_write(const uint8_t* d, size_t n) override { tx.insert(tx.end(), d, d + n); }
  uint16_t tof_read_01mm() override { return tof; }
  void motors(const MotorCmd& c) override { last = c; }
  uint32_t boot_id() override { return boot; }
  // One host packet, framed as the host sends it, queued for the firmware to read.
  void send(uint8_t type, uint8_t seq, const uint8_t* body, uint8_t len) {
    uint8_t f[proto::kMaxFrame + 2];
    size_t n = proto::encode_frame(type, seq, body, len, f);
    rx.insert(rx.end(), f, f + n);
  }
  // The packets the firmware wrote since the last call.
  std::vector<proto::Packet> drain() {
    std::vector<proto::Packet> out;
    proto::Parser p;
    proto::Packet pk;
    for (uint8_t b : tx)
      if (p.feed(b, pk)) out.push_back(pk);
    tx.clear();
    return out;
  }
};
