// Unit tests of the firmware core, built and run on the host with g++ (make test).
// A tiny check macro instead of a framework: the firmware has no dependencies and neither do these.
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <vector>

#include "../src/firmware.h"
#include "../src/pid.h"
#include "../src/protocol.h"
#include "../host/memory_hal.h"

static int failures = 0, checks = 0;
#define CHECK(cond)                                                           \
  do {                                                                        \
    ++checks;                                                                 \
    if (!(cond)) {                                                            \
      ++failures;                                                             \
      fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
    }                                                                         \
  } while (0)

using namespace proto;

static std::vector<uint8_t> frame(uint8_t type, uint8_t seq, const std::vector<uint8_t>& body) {
  uint8_t out[kMaxFrame + 2];
  size_t n = encode_frame(type, seq, body.data(), (uint8_t)body.size(), out);
  return std::vector<uint8_t>(out, out + n);
}

static std::vector<uint8_t> from_hex(const char* hex) {
  std::vector<uint8_t> v;
  for (size_t i = 0; hex[i] && hex[i + 1]; i += 2) {
    unsigned b;
    sscanf(hex + i, "%2x", &b);
    v.push_back((uint8_t)b);
  }
  return v;
}

// ------------------------------------------------------------------ protocol

static void test_crc_and_golden() {
  CHECK(crc16((const uint8_t*)"123456789", 9) == 0x29B1);
  // ActionCmd(id=7, UP, effort=500, 300 ms) with seq 3: the same bytes the Python codec produces
  // (tests/bridge/test_protocol.py::test_golden_frames).
  std::vector<uint8_t> body = {7, 0, 0, 0, UP, 0xF4, 0x01, 0x2C, 0x01};
  CHECK(frame(kAction, 3, body) == from_hex("00050303090701010801f4012c014ef600"));
  CHECK(frame(kStop, 0, {}) == from_hex("00020401035c1000"));
}

static void test_cobs_roundtrip() {
  uint8_t in[600], enc[620], dec[620];
  for (int trial = 0; trial < 50; ++trial) {
    size_t n = (size_t)(trial * 13 % 600);
    for (size_t i = 0; i < n; ++i) in[i] = (uint8_t)((i * 7 + trial) % (trial % 3 == 0 ? 2 : 256));
    size_t m = cobs_encode(in, n, enc);
    CHECK(memchr(enc, 0, m) == nullptr);
    int k = cobs_decode(enc, m, dec);
    CHECK(k == (int)n);
    CHECK(memcmp(in, dec, n) == 0);
  }
}

static void test_parser_resync() {
  Parser p;
  Packet pk;
  std::vector<uint8_t> good = frame(kHeartbeat, 9, {1, 2, 3, 4});
  std::vector<uint8_t> stream = {0x11, 0x22, 0x00, 0x33};
  stream.insert(stream.end(), good.begin(), good.end());
  std::vector<uint8_t> cut(good.begin(), good.end() - 3);  // lost tail, then a good frame
  stream.insert(stream.end(), cut.begin(), cut.end());
  stream.insert(stream.end(), good.begin(), good.end());
  std::vector<uint8_t> dup = good;  // a duplicated byte
  dup.insert(dup.begin() + 4, dup[4]);
  stream.insert(stream.end(), dup.begin(), dup.end());
  for (int i = 0; i < 200; ++i) stream.push_back(0x55);  // long run without a delimiter
  stream.insert(stream.end(), good.begin(), good.end());
  int found = 0;
  for (uint8_t b : stream)
    if (p.feed(b, pk)) {
      ++found;
      CHECK(pk.type == kHeartbeat && pk.seq == 9 && pk.len == 4 && pk.body[3] == 4);
    }
  CHECK(found == 3);
  CHECK(p.stats.overflows >= 1);
  CHECK(p.stats.bad_frames >= 2);
  // The longest frame: a 40-byte body without zeros is a COBS block of exactly kMaxFrame bytes.
  std::vector<uint8_t> body;
  for (uint8_t i = 1; i <= kMaxBody; ++i) body.push_back(i);
  std::vector<uint8_t> longest = frame(0x3E, 1, body);
  CHECK(longest.size() == (size_t)kMaxFrame + 2);
  Parser q;
  found = 0;
  for (uint8_t b : longest)
    if (q.feed(b, pk)) found += pk.len == kMaxBody && pk.body[39] == 40;
  CHECK(found == 1 && q.stats.overflows == 0);
  // One byte more without a delimiter overflows; the parser is in sync again at the next frame.
  std::vector<uint8_t> over(1, 0);
  over.insert(over.end(), kMaxFrame + 1, 0x07);
  over.insert(over.end(), longest.begin(), longest.end());
  found = 0;
  for (uint8_t b : over)
    if (q.feed(b, pk)) ++found;
  CHECK(found == 1 && q.stats.overflows == 1);
}

// ------------------------------------------------------------------ PID

static void test_pid() {
  Pid pid;
  PidGains g = {20.0f, 0.0f, 0.0f};
  pid.set_gains(g);
  CHECK(fabsf(pid.update(20.0f, 19.0f) - 20.0f) < 1e-4f);  // 1 mm too close -> +20 counts (away)
  CHECK(fabsf(pid.update(20.0f, 21.0f) + 20.0f) < 1e-4f);
  // Derivative on the measurement: a setpoint jump gives no kick beyond the P term.
  g = {0.0f, 0.0f, 5.0f};
  pid.set_gains(g);
  pid.update(20.0f, 20.0f);
  CHECK(fabsf(pid.update(25.0f, 20.0f)) < 1e-4f);
  CHECK(fabsf(pid.update(25.0f, 21.0f) + 5.0f) < 1e-4f);
  // Anti-windup: a long saturation does not store a huge integral.
  g = {20.0f, 0.1f, 5.0f};
  pid.set_gains(g);
  for (int i = 0; i < 2000; ++i) pid.update(20.0f, 0.0f);  // 20 mm error: saturated at +255
  CHECK(pid.saturated());
  CHECK(pid.integral() * 0.1f <= 255.0f + 1e-3f);
  int ticks = 0;
  while (pid.update(20.0f, 22.0f) > 0.0f && ticks < 1000) ++ticks;  // error flips sign
  CHECK(ticks < 5);  // without anti-windup this takes thousands of ticks
}

// ------------------------------------------------------------------ firmware core

// The unit tests' board: MemoryHal plus a stall input and an observed hardware watchdog.
class FakeHal : public MemoryHal {
 public:
  FakeHal() {
    tof = 200;  // 20.0 mm
    boot = 1234;
  }
  bool stall = false;
  bool stalled() override { return stall; }
  // The hardware watchdog, observed: time-out, kicks, and the longest gap between kicks.
  uint16_t wdt_timeout_ms = 0;
  uint32_t wdt_kicks = 0, wdt_last_kick_us = 0, wdt_max_gap_us = 0;
  uint8_t cause = 0;
  void watchdog_enable(uint16_t ms) override {
    wdt_timeout_ms = ms;
    wdt_last_kick_us = t_us;
  }
  void watchdog_kick() override {
    if (wdt_kicks && t_us - wdt_last_kick_us > wdt_max_gap_us) wdt_max_gap_us = t_us - wdt_last_kick_us;
    ++wdt_kicks;
    wdt_last_kick_us = t_us;
  }
  uint8_t reset_cause() override { return cause; }
  // Would the AVR's WDT have reset the chip by now?
  bool wdt_expired() const { return wdt_timeout_ms && t_us - wdt_last_kick_us > wdt_timeout_ms * 1000u; }
  using MemoryHal::send;
  void send(uint8_t type, uint8_t seq, const std::vector<uint8_t>& body) {
    MemoryHal::send(type, seq, body.data(), (uint8_t)body.size());
  }
};

static void run(fw::Firmware& f, FakeHal& h, uint32_t ms) {
  for (uint32_t i = 0; i < ms; ++i) {
    h.t_us += 1000;
    f.poll();
  }
}

static std::vector<uint8_t> action_body(uint32_t id, uint8_t prim, uint16_t effort, uint16_t dur) {
  std::vector<uint8_t> b(9);
  put_u32(b.data(), id);
  b[4] = prim;
  put_u16(b.data() + 5, effort);
  put_u16(b.data() + 7, dur);
  return b;
}

static const Packet* find_type(const std::vector<Packet>& v, uint8_t type, int nth = 0) {
  for (const Packet& p : v)
    if (p.type == type && nth-- == 0) return &p;
  return nullptr;
}

static void heartbeat(FakeHal& h) { h.send(kHeartbeat, 0, {0, 0, 0, 0}); }

static void test_action_lifecycle() {
  FakeHal h;
  fw::Firmware f(h);
  f.begin();
  CHECK(f.mode() == MODE_WATCHDOG);  // motors off until a host talks
  h.send(kHello, 0, {1, 7, 0, 0, 0});
  h.send(kAction, 1, action_body(42, UP, 600, 300));
  run(f, h, 5);
  std::vector<Packet> out = h.drain();
  const Packet* ack = find_type(out, kAck);
  CHECK(ack && ack->body[0] == kAction && ack->body[1] == 1 && ack->body[2] == ACK_OK && get_u32(ack->body + 3) == 42);
  CHECK(find_type(out, kHelloReply) && get_u32(find_type(out, kHelloReply)->body + 3) == 1234);
  CHECK(f.mode() == MODE_ACTION);
  run(f, h, 20);
  CHECK(h.last.m[0] > 500 && h.last.m[3] > 500);  // vertical: all four wheels forward
  for (int i = 0; i < 6; ++i) {
    heartbeat(h);
    run(f, h, 50);
  }
  CHECK(f.mode() == MODE_IDLE);
  out = h.drain();
  bool done = false;
  for (const Packet& p : out)
    if (p.type == kActionEvent && get_u32(p.body) == 42 && p.body[4] == AS_DONE) {
      done = true;
      uint16_t el = get_u16(p.body + 6);
      CHECK(el >= 300 && el <= 302);
    }
  CHECK(done);
  CHECK(abs(h.last.m[0] - h.last.m[2]) < 50);  // only the PID's pitch term is left
  CHECK(find_type(out, kTof) != nullptr);
  CHECK(find_type(out, kState) != nullptr);
  // Same id again: acknowledged as a duplicate and not run.
  h.send(kAction, 2, action_body(42, UP, 600, 300));
  run(f, h, 3);
  out = h.drain();
  ack = find_type(out, kAck);
  CHECK(ack && ack->body[2] == ACK_DUPLICATE);
  CHECK(f.mode() == MODE_IDLE);
  // Query says it was done.
  h.send(kQueryAction, 3, {42, 0, 0, 0});
  run(f, h, 2);
  out = h.drain();
  const Packet* ev = find_type(out, kActionEvent);
  CHECK(ev && ev->body[4] == AS_DONE);
  // Same session after a reconnect keeps the memory; a new session clears it.
  h.send(kHello, 4, {1, 7, 0, 0, 0});
  h.send(kAction, 5, action_body(42, UP, 600, 100));
  run(f, h, 2);
  CHECK(find_type(h.drain(), kAck, 0)->body[2] == ACK_DUPLICATE);
  h.send(kHello, 6, {1, 8, 0, 0, 0});
  h.send(kAction, 7, action_body(42, LEFT, 600, 100));
  run(f, h, 2);
  out = h.drain();
  CHECK(find_type(out, kAck) && find_type(out, kAck)->body[2] == ACK_OK);
  run(f, h, 10);
  CHECK(h.last.m[0] > 0 && h.last.m[1] < 0);  // yaw: left and right wheels opposite
  // Busy while running, bad arguments rejected.
  h.send(kAction, 8, action_body(43, UP, 600, 100));
  h.send(kAction, 9, action_body(44, UP, 1001, 100));
  h.send(kAction, 10, action_body(0, UP, 100, 100));
  run(f, h, 2);
  out = h.drain();
  CHECK(find_type(out, kAck, 0)->body[2] == ACK_BUSY);
  CHECK(find_type(out, kAck, 1)->body[2] == ACK_BAD_ARG);
  CHECK(find_type(out, kAck, 2)->body[2] == ACK_BAD_ARG);
  // Unknown type rejected with an ack that names it.
  h.send(0x3E, 11, {});
  run(f, h, 2);
  out = h.drain();
  ack = find_type(out, kAck);
  CHECK(ack && ack->body[0] == 0x3E && ack->body[2] == ACK_UNKNOWN_TYPE);
}

static void test_watchdog() {
  FakeHal h;
  fw::Firmware f(h);
  f.begin();
  h.send(kHello, 0, {1, 1, 0, 0, 0});
  h.send(kAction, 1, action_body(5, UP, 800, 3000));
  run(f, h, 2);
  uint32_t last_host = h.millis() - 1;
  uint32_t stopped_at = 0;
  for (int i = 0; i < 400 && !stopped_at; ++i) {
    run(f, h, 1);
    if (h.last.m[0] == 0 && h.last.m[1] == 0 && h.last.m[2] == 0 && h.last.m[3] == 0) stopped_at = h.millis();
  }
  CHECK(stopped_at > 0);
  CHECK(stopped_at - last_host <= fw::kWatchdogMs + 2);
  CHECK(stopped_at - last_host >= fw::kWatchdogMs);
  CHECK(f.mode() == MODE_WATCHDOG);
  std::vector<Packet> out = h.drain();
  bool failed = false, fault = false;
  for (const Packet& p : out) {
    if (p.type == kActionEvent && p.body[4] == AS_FAILED && p.body[5] == FR_WATCHDOG) failed = true;
    if (p.type == kFault && p.body[4] == FAULT_WATCHDOG) fault = true;
  }
  CHECK(failed && fault);
  heartbeat(h);
  run(f, h, 2);
  CHECK(f.mode() == MODE_IDLE);  // the action is not resumed
}

static void test_estop_and_params() {
  FakeHal h;
  fw::Firmware f(h);
  f.begin();
  h.send(kHello, 0, {1, 1, 0, 0, 0});
  h.send(kAction, 1, action_body(9, DOWN, 800, 2000));
  run(f, h, 30);
  CHECK(h.last.m[0] < -500);
  h.send(kEStop, 2, {1});
  run(f, h, 1);
  CHECK(h.last.m[0] == 0 && h.last.m[1] == 0 && h.last.m[2] == 0 && h.last.m[3] == 0);
  CHECK(f.mode() == MODE_ESTOP);
  h.send(kAction, 3, action_body(10, UP, 800, 200));
  run(f, h, 2);
  std::vector<Packet> out = h.drain();
  bool estop_fail = false;
  for (const Packet& p : out)
    if (p.type == kActionEvent && get_u32(p.body) == 9 && p.body[4] == AS_FAILED && p.body[5] == FR_ESTOP) estop_fail = true;
  CHECK(estop_fail);
  const Packet* last_ack = nullptr;
  for (const Packet& p : out)
    if (p.type == kAck) last_ack = &p;
  CHECK(last_ack && last_ack->body[2] == ACK_ESTOP);
  h.send(kEStop, 4, {0});
  run(f, h, 2);
  CHECK(f.mode() == MODE_IDLE);
  // Parameters: NaN and negative gains rejected, a valid set applied.
  std::vector<uint8_t> b(17);
  put_f32(b.data(), NAN);
  put_f32(b.data() + 4, 0.1f);
  put_f32(b.data() + 8, 5.0f);
  put_f32(b.data() + 12, 16.0f);
  b[16] = 1;
  h.drain();
  h.send(kSetParams, 5, b);
  put_f32(b.data(), 30.0f);
  h.send(kSetParams, 6, b);
  run(f, h, 2);
  out = h.drain();
  CHECK(find_type(out, kAck, 0)->body[2] == ACK_BAD_ARG);
  CHECK(find_type(out, kAck, 1)->body[2] == ACK_OK);
  CHECK(fabsf(f.setpoint_mm() - 16.0f) < 1e-6f);
  CHECK(fabsf(f.pid().gains().kp - 30.0f) < 1e-6f);
}

static void test_hardware_watchdog() {
  FakeHal h;
  fw::Firmware f(h);
  CHECK(h.wdt_timeout_ms == 0);
  f.begin();
  CHECK(h.wdt_timeout_ms == fw::kHwWatchdogMs);  // armed at the end of begin()
  std::vector<Packet> out = h.drain();
  const Packet* boot = find_type(out, kFault);
  CHECK(boot && boot->body[4] == FAULT_BOOT && get_u16(boot->body + 5) == 0);
  // A healthy loop (1 kHz passes, a host that talks, an action running) kicks at every tick.
  h.send(kHello, 0, {1, 1, 0, 0, 0});
  h.send(kAction, 1, action_body(3, UP, 700, 1000));
  for (int ms = 0; ms < 2000; ++ms) {
    if (ms % 50 == 0) heartbeat(h);
    run(f, h, 1);
    CHECK(!h.wdt_expired());
  }
  CHECK(h.wdt_kicks >= 170);                   // 90 Hz for 2 s
  CHECK(h.wdt_max_gap_us <= fw::kTickUs + 1000);  // one tick, to the 1 ms pass granularity
  // Idle, in the firmware's own WATCHDOG mode (host silent, motors off): the loop is still healthy.
  run(f, h, 500);
  CHECK(f.mode() == MODE_WATCHDOG && !h.wdt_expired());
  // A stalled pass (the main loop hung for 200 ms, e.g. a spinning driver): the tick after it is
  // late, so it does not kick, and the WDT has expired meanwhile.
  uint32_t kicks = h.wdt_kicks;
  h.t_us += 200000;
  CHECK(h.wdt_expired());
  f.poll();
  CHECK(h.wdt_kicks == kicks);
  run(f, h, 20);  // back on the grid: kicks again
  CHECK(h.wdt_kicks > kicks && !h.wdt_expired());
  // A loop that stays late (a 30 ms pass, every pass) never kicks: the WDT resets the chip.
  kicks = h.wdt_kicks;
  for (int i = 0; i < 10; ++i) {
    h.t_us += 30000;
    f.poll();
  }
  CHECK(h.wdt_kicks == kicks && h.wdt_expired());
  run(f, h, 20);
  // A stopped clock (Timer0 dead, interrupts off): no ticks, so no kicks.
  kicks = h.wdt_kicks;
  for (int i = 0; i < 1000; ++i) f.poll();
  CHECK(h.wdt_kicks == kicks);
  // A flood of bytes does not starve the kicks (64 bytes a pass, 1 ms a pass).
  for (int i = 0; i < 300; ++i) {
    for (int k = 0; k < 64; ++k) h.rx.push_back((uint8_t)(0x55 + k));
    run(f, h, 1);
    CHECK(!h.wdt_expired());
  }
}

static void test_boot_after_watchdog_reset() {
  FakeHal h;
  h.cause = RESET_WATCHDOG;
  fw::Firmware f(h);
  f.begin();
  CHECK(f.mode() == MODE_WATCHDOG);  // motors off until a host talks, as after any reset
  CHECK(h.last.m[0] == 0 && h.last.m[1] == 0 && h.last.m[2] == 0 && h.last.m[3] == 0);
  CHECK(f.reset_cause() == RESET_WATCHDOG);
  std::vector<Packet> out = h.drain();
  const Packet* boot = find_type(out, kFault);
  CHECK(boot && boot->body[4] == FAULT_BOOT && get_u16(boot->body + 5) == RESET_WATCHDOG);
  h.send(kHello, 0, {1, 1, 0, 0, 0});
  run(f, h, 2);
  out = h.drain();
  const Packet* hello = find_type(out, kHelloReply);
  CHECK(hello && (hello->body[7] & fw::kHelloWatchdogReset) && !(hello->body[7] & fw::kHelloEstopLatched));
  // A power-on reset does not raise the flag; unknown MCUSR bits are masked off.
  FakeHal h2;
  h2.cause = RESET_POWER_ON | 0xF0;
  fw::Firmware f2(h2);
  f2.begin();
  CHECK(f2.reset_cause() == RESET_POWER_ON);
  h2.send(kHello, 0, {1, 1, 0, 0, 0});
  run(f2, h2, 2);
  out = h2.drain();
  hello = find_type(out, kHelloReply);
  CHECK(hello && hello->body[7] == 0);
}

static void test_pid_closes_loop() {
  // A first-order pitch plant: distance rate proportional to the pitch command plus a constant
  // drift that tips the body back (distance grows). The loop must hold the setpoint.
  FakeHal h;
  fw::Firmware f(h);
  f.begin();
  h.send(kHello, 0, {1, 1, 0, 0, 0});
  float d = 25.0f;
  double sum_err = 0;
  int n = 0;
  for (int ms = 0; ms < 6000; ++ms) {
    if (ms % 50 == 0) heartbeat(h);
    h.tof = (uint16_t)(d * 10.0f + 0.5f);
    run(f, h, 1);
    float pitch = (h.last.m[0] + h.last.m[1] - h.last.m[2] - h.last.m[3]) / 4000.0f;
    d += 0.001f * (40.0f * pitch + 0.8f);  // mm/s at full command, drift in mm/s
    if (ms > 3000) {
      sum_err += fabsf(d - 20.0f);
      ++n;
    }
  }
  CHECK(sum_err / n < 0.2);
}

// The first-order pitch plant of test_pid_closes_loop, with what the sensor sees on top: the true
// distance d plus `obstacle` mm (negative: something nearer than the stem in the beam) plus `shift`.
struct PitchPlant {
  float d = 25.0f;
  float pitch = 0.0f;
  std::vector<Packet> out;
  void step(fw::Firmware& f, FakeHal& h, int ms, float obstacle, float shift) {
    if (ms % 50 == 0) heartbeat(h);
    h.tof = (uint16_t)((d + obstacle + shift) * 10.0f + 0.5f);
    run(f, h, 1);
    pitch = (h.last.m[0] + h.last.m[1] - h.last.m[2] - h.last.m[3]) / 4000.0f;
    d += 0.001f * (40.0f * pitch + 0.8f);
    std::vector<Packet> o = h.drain();
    out.insert(out.end(), o.begin(), o.end());
  }
};

// A started, linked Nano on the pitch plant, run 4 s until the distance settles at the setpoint.
struct SettledPitch {
  FakeHal h;
  fw::Firmware f{h};
  PitchPlant pl;
  SettledPitch() {
    f.begin();
    h.send(kHello, 0, {1, 1, 0, 0, 0});
    for (int ms = 0; ms < 4000; ++ms) pl.step(f, h, ms, 0.0f, 0.0f);
  }
};

static int count_fault(const std::vector<Packet>& v, uint8_t code) {
  int n = 0;
  for (const Packet& p : v)
    if (p.type == kFault && p.body[4] == code) ++n;
  return n;
}

static void test_tof_jump_is_held() {
  // A 10 mm step nearer for 200 ms (a stake or a leaf stalk in the beam) must not move the pitch:
  // without the gate the PID answers it with its full output (Kp x 10 mm = 200 of 255 counts).
  SettledPitch rig;
  FakeHal& h = rig.h;
  fw::Firmware& f = rig.f;
  PitchPlant& pl = rig.pl;
  CHECK(fabsf(pl.d - 20.0f) < 0.5f);
  float before = pl.pitch;
  float worst = 0.0f;
  bool held_flag = false;
  pl.out.clear();
  for (int ms = 4000; ms < 4200; ++ms) {
    pl.step(f, h, ms, -10.0f, 0.0f);
    worst = fmaxf(worst, fabsf(pl.pitch - before));
  }
  for (const Packet& p : pl.out)
    if (p.type == kState && (p.body[5] & SF_TOF_HELD)) held_flag = true;
  CHECK(worst < 0.05f);       // the command is held (the full answer would be ~0.78)
  CHECK(fabsf(pl.d - 20.0f) < 0.5f);
  CHECK(held_flag);           // the State flags say the reading is being held
  CHECK(count_fault(pl.out, FAULT_TOF_IMPLAUSIBLE) == 0);  // 200 ms is within the bound
  pl.out.clear();
  for (int ms = 4200; ms < 5000; ++ms) pl.step(f, h, ms, 0.0f, 0.0f);
  CHECK(fabsf(pl.d - 20.0f) < 0.5f);
  for (const Packet& p : pl.out)
    if (p.type == kState) CHECK(!(p.body[5] & SF_TOF_HELD));

  // Longer than 45 ticks: one Fault(TOF_IMPLAUSIBLE) with the reading, and the hold goes on
  // (following the support is what would tip the body); the stem seen again ends it.
  pl.out.clear();
  for (int ms = 5000; ms < 8000; ++ms) {
    pl.step(f, h, ms, -10.0f, 0.0f);
    worst = fmaxf(worst, fabsf(pl.pitch - before));
  }
  CHECK(count_fault(pl.out, FAULT_TOF_IMPLAUSIBLE) == 1);
  const Packet* fault = nullptr;
  for (const Packet& p : pl.out)
    if (p.type == kFault && p.body[4] == FAULT_TOF_IMPLAUSIBLE) fault = &p;
  CHECK(fault && get_u16(fault->body + 5) >= 95 && get_u16(fault->body + 5) <= 105);  // ~10 mm
  CHECK(fault && get_u32(fault->body) >= 5490 && get_u32(fault->body) <= 5530);
  CHECK(worst < 0.05f);
  CHECK(fabsf(pl.d - 20.0f) < 1.0f);
  pl.out.clear();
  for (int ms = 8000; ms < 10000; ++ms) pl.step(f, h, ms, 0.0f, 0.0f);
  CHECK(fabsf(pl.d - 20.0f) < 0.5f);
  CHECK(count_fault(pl.out, FAULT_TOF_IMPLAUSIBLE) == 0);
  for (const Packet& p : pl.out)
    if (p.type == kState) CHECK(!(p.body[5] & SF_TOF_HELD));
}

static void test_slow_tof_change_is_followed() {
  // The stem surface receding 10 mm over 1 s (0.11 mm a tick, e.g. a thinning stem seen at an
  // angle) is real: the PID follows it, the distance read returns to the setpoint, nothing held.
  SettledPitch rig;
  FakeHal& h = rig.h;
  fw::Firmware& f = rig.f;
  PitchPlant& pl = rig.pl;
  pl.out.clear();
  for (int ms = 4000; ms < 8000; ++ms) {
    float shift = ms < 5000 ? 10.0f * (ms - 4000) / 1000.0f : 10.0f;
    pl.step(f, h, ms, 0.0f, shift);
  }
  CHECK(fabsf(pl.d + 10.0f - 20.0f) < 0.5f);  // the reading is back at the setpoint
  CHECK(count_fault(pl.out, FAULT_TOF_IMPLAUSIBLE) == 0);
  for (const Packet& p : pl.out)
    if (p.type == kState) CHECK(!(p.body[5] & SF_TOF_HELD));
}

int main() {
  test_crc_and_golden();
  test_cobs_roundtrip();
  test_parser_resync();
  test_pid();
  test_action_lifecycle();
  test_watchdog();
  test_estop_and_params();
  test_hardware_watchdog();
  test_boot_after_watchdog_reset();
  test_pid_closes_loop();
  test_tof_jump_is_held();
  test_slow_tof_change_is_followed();
  printf("%d checks, %d failures\n", checks, failures);
  return failures ? 1 : 0;
}
