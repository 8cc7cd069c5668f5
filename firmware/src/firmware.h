// The firmware core: protocol handling, timed actions, the 90 Hz pitch PID, the watchdog and the
// e-stop. Hardware-free (everything goes through Hal), so the same code runs on the Nano, in the
// host build behind a pseudo-terminal, and in the unit tests. sim/firmware_emulator.py is its
// Python port; tests/firmware/test_firmware_native.py (PID, constants) and
// tests/firmware/test_firmware_tof_gate.py (the ToF gate, tick for tick) keep the two in step.
#pragma once
#include <stdint.h>
#include "hal.h"
#include "pid.h"
#include "protocol.h"

namespace fw {

const uint8_t kFwMajor = 1, kFwMinor = 0;
const uint32_t kTickUs = 11111;        // 90 Hz control tick (paper)
const uint32_t kWatchdogMs = 250;      // motors stop this long after the last host packet
const uint32_t kStatePeriodMs = 100;   // motor and PID telemetry at 10 Hz
const uint16_t kMaxActionMs = 5000;    // longest single motion accepted
const uint8_t kTofLostTicks = 9;       // 100 ms of invalid ToF raises a fault
const uint8_t kRing = 16;              // action ids remembered for de-duplication
// The ToF plausibility gate. Between two 90 Hz ticks the stem surface moves at most ~0.4 mm under
// the sensor (35 mm lever x ~1 rad/s pitch rate x 11.1 ms; the climb along a tapering stem adds
// hundredths), and two VL6180X readings of a still surface differ by up to ~3.5 mm (3 sigma,
// whole-mm reports). A reading nearer than the last accepted one by more than that is something
// else in the beam (a stake, a string, a leaf stalk): the PID is frozen and the pitch command held
// at the average of its recent outputs (the command that held the body, without the sensor noise).
// A jump away is followed: nothing in the beam makes the stem look further, and pitching in presses
// the upper wheels onto the stem instead of lifting them off.
const uint16_t kTofJump01mm = 40;      // 4.0 mm
// A hold ends with a plausible reading, or with no reading, a pitch action, an e-stop, the
// watchdog or SetParams (these also forget the last good distance); one that lasts this many ticks (500 ms) is reported once, Fault(TOF_IMPLAUSIBLE),
// and goes on: following a support in the beam is what tips the body off the stem.
const uint8_t kTofHoldTicks = 45;
// The hardware watchdog (AVR WDT, Hal::watchdog_*): the chip resets when poll() has not kicked it
// for this long. Kicks come only from control ticks that keep the 90 Hz grid (lag <= 2 ticks), so
// about every 11 ms; 120 ms is ~11 ticks, several times the longest legitimate pass (a full
// 128-byte UART tx buffer drains in 11 ms) and under the 250 ms host watchdog. avr/hal_avr.cpp
// maps it to WDTO_120MS.
const uint16_t kHwWatchdogMs = 120;
// HelloReply flags
const uint8_t kHelloEstopLatched = 1, kHelloWatchdogReset = 2;

struct ActionRecord {
  uint32_t id;
  uint8_t state;
  uint8_t reason;
};

class Firmware {
 public:
  explicit Firmware(Hal& hal);
  void begin();
  // One pass of the main loop: read serial, run due timers. Call as often as possible.
  void poll();

  // Introspection for tests and the host build.
  uint8_t mode() const;
  const MotorCmd& motors() const { return motors_; }
  bool estop_latched() const { return estop_; }
  float setpoint_mm() const { return setpoint_mm_; }
  const Pid& pid() const { return pid_; }
  const proto::ParserStats& parser_stats() const { return parser_.stats; }
  uint8_t reset_cause() const { return reset_cause_; }

 private:
  void handle(const proto::Packet& p);
  void control_tick(uint32_t now_ms);
  void pid_tick(uint16_t d);
  void forget_tof_ref();
  void apply_motors();
  void finish_action(uint8_t state, uint8_t reason, uint32_t now_ms);
  void trip_watchdog(uint32_t now_ms);
  ActionRecord* find(uint32_t id);
  void remember(uint32_t id, uint8_t state, uint8_t reason);
  void send(uint8_t type, const uint8_t* body, uint8_t len);
  void send_ack(const proto::Packet& p, uint8_t code, uint32_t id);
  void send_event(uint32_t id, uint8_t state, uint8_t reason, uint16_t elapsed);
  void send_fault(uint8_t code, uint16_t detail);
  void send_state(uint32_t now_ms);

  Hal& hal_;
  proto::Parser parser_;
  Pid pid_;
  MotorCmd motors_ = {{0, 0, 0, 0}};
  uint8_t tx_seq_ = 0;
  uint32_t boot_id_ = 0;
  uint8_t reset_cause_ = 0;  // Hal::reset_cause() at begin(): RESET_* bits
  uint32_t session_ = 0;
  bool host_seen_ = false;
  uint32_t last_host_ms_ = 0;
  bool watchdog_ = true;  // motors stay off until a host talks to us
  bool estop_ = false;
  bool pid_enabled_ = true;
  float setpoint_mm_ = 20.0f;
  // running action
  bool running_ = false;
  uint32_t act_id_ = 0;
  uint8_t act_prim_ = proto::STOP;
  int16_t act_effort_ = 0;
  uint16_t act_duration_ = 0;
  uint32_t act_start_ms_ = 0;
  // control loop
  uint32_t last_tick_us_ = 0;
  uint32_t last_state_ms_ = 0;
  int16_t pitch_cmd_ = 0;
  bool tof_valid_ = false;
  uint8_t tof_bad_ticks_ = 0;
  bool tof_ref_valid_ = false;  // tof_ref_ holds the last accepted reading
  uint16_t tof_ref_ = 0;
  uint8_t tof_held_ticks_ = 0;  // consecutive ticks of an implausible reading (saturates at 255)
  float pitch_avg_ = 0.0f;      // average pitch command of the accepted ticks (1/32 per tick)
  ActionRecord ring_[kRing] = {};
  uint8_t ring_next_ = 0;
};

}  // namespace fw
