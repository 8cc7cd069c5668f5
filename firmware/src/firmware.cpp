#include "firmware.h"
#include <string.h>

using namespace proto;

namespace fw {

// Every member starts at the value its declaration gives it (firmware.h).
Firmware::Firmware(Hal& hal) : hal_(hal), pid_(255.0f) {}

void Firmware::begin() {
  boot_id_ = hal_.boot_id();
  // Whatever the reset cause (a hardware watchdog reset included) the core starts in WATCHDOG
  // mode, motors off, until a host talks to it. Fault(BOOT)'s detail and HelloReply's flags say
  // why the chip reset, so the host learns that the firmware hung (RESET_WATCHDOG).
  reset_cause_ = hal_.reset_cause() & (RESET_POWER_ON | RESET_EXTERNAL | RESET_BROWN_OUT | RESET_WATCHDOG);
  last_tick_us_ = hal_.micros();
  last_state_ms_ = hal_.millis();
  apply_motors();
  send_fault(FAULT_BOOT, reset_cause_);
  hal_.watchdog_enable(kHwWatchdogMs);
}

uint8_t Firmware::mode() const {
  if (estop_) return MODE_ESTOP;
  if (watchdog_) return MODE_WATCHDOG;
  if (running_) return MODE_ACTION;
  return MODE_IDLE;
}

void Firmware::poll() {
  Packet p;
  for (int i = 0; i < 64; ++i) {  // bounded, so a flood cannot starve the control loop
    int c = hal_.serial_read();
    if (c < 0) break;
    if (parser_.feed((uint8_t)c, p)) handle(p);
  }
  uint32_t now = hal_.millis();
  if (!watchdog_ && host_seen_ && (uint32_t)(now - last_host_ms_) > kWatchdogMs) trip_watchdog(now);
  if (running_ && (uint32_t)(now - act_start_ms_) >= act_duration_) finish_action(AS_DONE, FR_NONE, now);
  if (running_ && hal_.stalled()) {
    finish_action(AS_FAILED, FR_STALL, now);
    send_fault(FAULT_STALL, 0);
  }
  uint32_t us = hal_.micros();
  uint32_t lag = us - last_tick_us_;
  if (lag >= kTickUs) {
    // Keep the 90 Hz grid; if we fell more than two ticks behind, restart it instead of bursting.
    bool on_time = lag <= 2 * kTickUs;
    last_tick_us_ = on_time ? last_tick_us_ + kTickUs : us;
    control_tick(now);
    // The hardware watchdog is kicked here and nowhere else: only after a control tick that kept
    // the grid. A hung pass, a stopped clock (no ticks) or a loop that stays late resets the chip.
    if (on_time) hal_.watchdog_kick();
  }
  if ((uint32_t)(now - last_state_ms_) >= kStatePeriodMs) {
    last_state_ms_ = now;
    send_state(now);
  }
}

void Firmware::control_tick(uint32_t now_ms) {
  uint16_t d = hal_.tof_read_01mm();
  uint8_t body[7];
  put_u32(body, now_ms);
  put_u16(body + 4, d);
  body[6] = d == kTofInvalid ? 1 : 0;
  send(kTof, body, 7);

  tof_valid_ = d != kTofInvalid;
  if (tof_valid_) {
    tof_bad_ticks_ = 0;
  } else if (tof_bad_ticks_ < 255) {
    if (++tof_bad_ticks_ == kTofLostTicks) send_fault(FAULT_TOF_INVALID, kTofLostTicks);
  }

  bool pitch_action = running_ && (act_prim_ == PITCH_OUT || act_prim_ == PITCH_IN);
  if (estop_ || watchdog_) {
    pid_.reset();
    pitch_cmd_ = 0;
    forget_tof_ref();
  } else if (pitch_action) {
    // Open-loop pitch: PID paused (its integrator frozen), derivative restarts afterwards.
    pitch_cmd_ = act_prim_ == PITCH_OUT ? act_effort_ : (int16_t)-act_effort_;
    forget_tof_ref();  // the distance moves at full pitch rate: the next reading starts afresh
  } else if (pid_enabled_ && tof_valid_) {
    pid_tick(d);
  } else {
    // No reading (leaf in front of the sensor, out of range): do not chase a ghost; hold still.
    pitch_cmd_ = 0;
    pid_.reset();
    forget_tof_ref();
  }
  apply_motors();
}

void Firmware::pid_tick(uint16_t d) {
  // Only a jump nearer is held: something between the sensor and the stem can only shorten the
  // reading, and a shorter reading is the one that makes the PID tip the body off the stem. A
  // reading further away is the stem seen again (or the beam past it, which pitches the body in,
  // against the stem) and is followed.
  // And only below the setpoint: a jump that ends at or above setpoint - gate asks at most a mild
  // pitch out, and it is how the stem comes back after the reference was taken further away.
  bool seeded = tof_ref_valid_;
  bool accept = !seeded || d + kTofJump01mm >= tof_ref_ ||
                (float)(d + kTofJump01mm) / 10.0f >= setpoint_mm_;
  if (accept) {
    tof_ref_ = d;
    tof_ref_valid_ = true;
    tof_held_ticks_ = 0;
    float out = pid_.update(setpoint_mm_, d / 10.0f);
    pitch_cmd_ = (int16_t)(out * 1000.0f / 255.0f);
    pitch_avg_ = seeded ? pitch_avg_ + ((float)pitch_cmd_ - pitch_avg_) * 0.03125f : (float)pitch_cmd_;
    return;
  }
  // Implausible jump: the stem cannot have come that much nearer in a tick. Keep the PID's state
  // and the last good distance, and hold the average command; report a hold that lasts.
  if (tof_held_ticks_ < 255) ++tof_held_ticks_;
  if (tof_held_ticks_ == kTofHoldTicks) send_fault(FAULT_TOF_IMPLAUSIBLE, d);
  pitch_cmd_ = (int16_t)pitch_avg_;
}

void Firmware::forget_tof_ref() {
  tof_ref_valid_ = false;
  tof_held_ticks_ = 0;
}

void Firmware::apply_motors() {
  int16_t v = 0, y = 0;
  if (running_ && !estop_ && !watchdog_) {
    switch (act_prim_) {
      case UP: v = act_effort_; break;
      case DOWN: v = -act_effort_; break;
      case LEFT: y = act_effort_; break;
      case RIGHT: y = -act_effort_; break;
      default: break;
    }
  }
  int16_t p = (estop_ || watchdog_) ? 0 : pitch_cmd_;
  motors_ = mix(v, y, p);
  hal_.motors(motors_);
}

void Firmware::finish_action(uint8_t state, uint8_t reason, uint32_t now_ms) {
  if (!running_) return;
  running_ = false;
  ActionRecord* r = find(act_id_);
  if (r) {
    r->state = state;
    r->reason = reason;
  }
  uint32_t el = now_ms - act_start_ms_;
  send_event(act_id_, state, reason, el > 0xFFFF ? 0xFFFF : (uint16_t)el);
  if (state != AS_DONE) pitch_cmd_ = 0;
  apply_motors();
}

void Firmware::trip_watchdog(uint32_t now_ms) {
  watchdog_ = true;
  pitch_cmd_ = 0;
  pid_.reset();
  finish_action(AS_FAILED, FR_WATCHDOG, now_ms);
  apply_motors();
  uint32_t silent = now_ms - last_host_ms_;
  send_fault(FAULT_WATCHDOG, silent > 0xFFFF ? 0xFFFF : (uint16_t)silent);
}

ActionRecord* Firmware::find(uint32_t id) {
  for (uint8_t i = 0; i < kRing; ++i)
    if (ring_[i].id == id && id != 0) return &ring_[i];
  return 0;
}

void Firmware::remember(uint32_t id, uint8_t state, uint8_t reason) {
  ring_[ring_next_].id = id;
  ring_[ring_next_].state = state;
  ring_[ring_next_].reason = reason;
  ring_next_ = (uint8_t)((ring_next_ + 1) % kRing);
}

void Firmware::handle(const Packet& p) {
  if (!is_host_type(p.type)) {
    send_ack(p, ACK_UNKNOWN_TYPE, 0);
    return;
  }
  if (p.len != body_size(p.type)) {
    send_ack(p, ACK_BAD_ARG, 0);
    return;
  }
  uint32_t now = hal_.millis();
  host_seen_ = true;
  last_host_ms_ = now;
  if (watchdog_) {
    watchdog_ = false;
    pid_.reset();
  }
  switch (p.type) {
    case kHeartbeat:
      return;  // feeding the watchdog is all it does; no ack, to keep the line quiet
    case kHello: {
      uint32_t session = get_u32(p.body + 1);
      if (session != session_) {  // a new host process: forget the previous one's action ids
        memset(ring_, 0, sizeof(ring_));
        ring_next_ = 0;
        session_ = session;
      }
      uint8_t b[12];
      b[0] = kProtocolVersion;
      b[1] = kFwMajor;
      b[2] = kFwMinor;
      put_u32(b + 3, boot_id_);
      b[7] = (uint8_t)((estop_ ? kHelloEstopLatched : 0) |
                       ((reset_cause_ & RESET_WATCHDOG) ? kHelloWatchdogReset : 0));
      put_u32(b + 8, session_);
      send(kHelloReply, b, 12);
      return;
    }
    case kAction: {
      uint32_t id = get_u32(p.body);
      uint8_t prim = p.body[4];
      uint16_t effort = get_u16(p.body + 5);
      uint16_t dur = get_u16(p.body + 7);
      if (id == 0 || prim > PITCH_IN || effort > 1000 || dur > kMaxActionMs) {
        send_ack(p, ACK_BAD_ARG, id);
        return;
      }
      if (find(id)) {  // seen before: never execute one id twice
        send_ack(p, ACK_DUPLICATE, id);
        return;
      }
      if (estop_) {
        send_ack(p, ACK_ESTOP, id);
        return;
      }
      if (running_) {
        send_ack(p, ACK_BUSY, id);
        return;
      }
      remember(id, AS_RUNNING, FR_NONE);
      send_ack(p, ACK_OK, id);
      running_ = true;
      act_id_ = id;
      act_prim_ = prim;
      act_effort_ = (int16_t)effort;
      act_duration_ = dur;
      act_start_ms_ = now;
      send_event(id, AS_RUNNING, FR_NONE, 0);
      if (prim == STOP || dur == 0) finish_action(AS_DONE, FR_NONE, now);
      else apply_motors();
      return;
    }
    case kStop:
      finish_action(AS_FAILED, FR_STOPPED, now);
      send_ack(p, ACK_OK, 0);
      return;
    case kEStop:
      if (p.body[0]) {
        bool was = estop_;
        estop_ = true;
        pitch_cmd_ = 0;
        pid_.reset();
        finish_action(AS_FAILED, FR_ESTOP, now);
        apply_motors();
        if (!was) send_fault(FAULT_ESTOP, 1);
      } else {
        estop_ = false;
        pid_.reset();
      }
      send_ack(p, ACK_OK, 0);
      return;
    case kSetParams: {
      PidGains g;
      g.kp = get_f32(p.body);
      g.ki = get_f32(p.body + 4);
      g.kd = get_f32(p.body + 8);
      float sp = get_f32(p.body + 12);
      // NaN fails every comparison, so "!(x >= 0)" also rejects it.
      if (!(g.kp >= 0 && g.kp < 1e4f) || !(g.ki >= 0 && g.ki < 1e4f) || !(g.kd >= 0 && g.kd < 1e4f) ||
          !(sp > 0 && sp < 255.0f)) {
        send_ack(p, ACK_BAD_ARG, 0);
        return;
      }
      pid_.set_gains(g);
      forget_tof_ref();  // the PID starts afresh: so does the distance it trusts
      setpoint_mm_ = sp;
      pid_enabled_ = (p.body[16] & 1) != 0;
      send_ack(p, ACK_OK, 0);
      return;
    }
    case kQueryAction: {
      uint32_t id = get_u32(p.body);
      ActionRecord* r = find(id);
      uint16_t el = 0;
      if (r && running_ && act_id_ == id) {
        uint32_t e = now - act_start_ms_;
        el = e > 0xFFFF ? 0xFFFF : (uint16_t)e;
      }
      send_event(id, r ? r->state : (uint8_t)AS_UNKNOWN, r ? r->reason : (uint8_t)FR_NONE, el);
      return;
    }
  }
}

void Firmware::send(uint8_t type, const uint8_t* body, uint8_t len) {
  uint8_t frame[kMaxFrame + 2];
  size_t n = encode_frame(type, tx_seq_++, body, len, frame);
  hal_.serial_write(frame, n);
}

void Firmware::send_ack(const Packet& p, uint8_t code, uint32_t id) {
  uint8_t b[7];
  b[0] = p.type;
  b[1] = p.seq;
  b[2] = code;
  put_u32(b + 3, id);
  send(kAck, b, 7);
}

void Firmware::send_event(uint32_t id, uint8_t state, uint8_t reason, uint16_t elapsed) {
  uint8_t b[8];
  put_u32(b, id);
  b[4] = state;
  b[5] = reason;
  put_u16(b + 6, elapsed);
  send(kActionEvent, b, 8);
}

void Firmware::send_fault(uint8_t code, uint16_t detail) {
  uint8_t b[7];
  put_u32(b, hal_.millis());
  b[4] = code;
  put_u16(b + 5, detail);
  send(kFault, b, 7);
}

void Firmware::send_state(uint32_t now_ms) {
  uint8_t b[32];
  put_u32(b, now_ms);
  b[4] = mode();
  uint8_t flags = 0;
  if (!estop_ && !watchdog_ && pid_enabled_ && tof_valid_) flags |= SF_PID_ACTIVE;
  if (tof_valid_) flags |= SF_TOF_VALID;
  if (pid_.saturated()) flags |= SF_PID_SATURATED;
  if (estop_) flags |= SF_ESTOP_LATCHED;
  if (tof_held_ticks_ > 0) flags |= SF_TOF_HELD;
  b[5] = flags;
  put_u32(b + 6, running_ ? act_id_ : 0);
  for (uint8_t i = 0; i < 4; ++i) put_u16(b + 10 + 2 * i, (uint16_t)motors_.m[i]);
  put_u16(b + 18, (uint16_t)(int16_t)pid_.last_out());
  put_f32(b + 20, pid_.last_error());
  put_f32(b + 24, pid_.integral());
  put_f32(b + 28, setpoint_mm_);
  send(kState, b, 32);
}

}  // namespace fw
