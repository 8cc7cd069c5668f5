// The thin hardware layer. The firmware core (firmware.cpp) only talks to the board through it:
// hal_avr.cpp implements it on the ATmega328P registers, host/main.cpp on a pseudo-terminal and
// a text plant channel, the unit tests on plain variables.
#pragma once
#include <stdint.h>
#include <stddef.h>
#include "motion.h"

class Hal {
 public:
  virtual uint32_t millis() = 0;
  virtual uint32_t micros() = 0;
  virtual int serial_read() = 0;                              // next byte or -1
  virtual void serial_write(const uint8_t* data, size_t n) = 0;
  virtual uint16_t tof_read_01mm() = 0;                        // 0.1 mm, 0xFFFF when none
  virtual void motors(const MotorCmd& cmd) = 0;               // permille, applied at once
  virtual bool stalled() { return false; }                    // no current sensing on the Nano
  virtual uint32_t boot_id() = 0;                             // differs at every reset

 protected:
  ~Hal() {}  // never deleted through a Hal*: no virtual destructor, no operator delete on AVR
};
