// VL6180X time-of-flight sensor on the ATmega328P's TWI (I2C) bus, continuous ranging at ~100 Hz.
#pragma once
#include <stdint.h>

namespace vl6180x {
// Loads ST's mandatory settings (AN4545) and starts continuous ranging. false if no sensor.
bool begin();
// The newest range in 0.1 mm, 0xFFFF when there is none (sensor error, out of range, stale).
uint16_t read_01mm(uint32_t now_ms);
}  // namespace vl6180x
