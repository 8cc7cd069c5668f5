#include "pid.h"

static float clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }

float Pid::update(float setpoint, float measured) {
  float err = setpoint - measured;
  float dmeas = has_prev_ ? (measured - prev_meas_) : 0.0f;
  prev_meas_ = measured;
  has_prev_ = true;
  float p = gains_.kp * err;
  float d = -gains_.kd * dmeas;
  float trial = p + gains_.ki * (integral_ + err) + d;
  bool pushes_further = (trial > limit_ && err > 0.0f) || (trial < -limit_ && err < 0.0f);
  if (!pushes_further) integral_ += err;
  if (gains_.ki > 0.0f) {
    float imax = limit_ / gains_.ki;
    integral_ = clampf(integral_, -imax, imax);
  }
  float out = p + gains_.ki * integral_ + d;
  saturated_ = out > limit_ || out < -limit_;
  out = clampf(out, -limit_, limit_);
  last_error_ = err;
  last_out_ = out;
  return out;
}
