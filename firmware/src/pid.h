// Pitch PID on the VL6180X distance (paper: Kp = 20, Kd = 5, Ki = 0.1 at 90 Hz).
//
// Units: error in mm (setpoint - measured), output in Arduino PWM counts (+-255), gains per
// 90 Hz tick (the integral is the sum of errors over ticks, the derivative the change of the
// measurement over one tick): the plain discrete form an Arduino sketch uses, which is the only
// reading under which the paper's Ki = 0.1 is not negligible.
// Derivative on the measurement, not the error, so a setpoint change gives no kick.
// Anti-windup: conditional integration (no integration while the output is saturated in the
// direction of the error) plus a clamp so Ki * integral alone never exceeds the output limit.
// Positive output tilts the body top away from the stem, which increases the distance.
#pragma once

struct PidGains {
  float kp, ki, kd;
};

class Pid {
 public:
  explicit Pid(float out_limit = 255.0f) : limit_(out_limit) { gains_.kp = 20.0f; gains_.ki = 0.1f; gains_.kd = 5.0f; reset(); }
  void set_gains(const PidGains& g) { gains_ = g; reset(); }
  const PidGains& gains() const { return gains_; }
  void reset() { integral_ = 0.0f; has_prev_ = false; saturated_ = false; last_error_ = 0.0f; last_out_ = 0.0f; }
  float update(float setpoint, float measured);
  float integral() const { return integral_; }
  float last_error() const { return last_error_; }
  float last_out() const { return last_out_; }
  bool saturated() const { return saturated_; }

 private:
  PidGains gains_;
  float limit_;
  float integral_;
  float prev_meas_;
  bool has_prev_;
  bool saturated_;
  float last_error_;
  float last_out_;
};
