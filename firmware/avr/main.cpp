// ATmega328P entry point: the HAL, the firmware core, and the main loop.
#include "../src/firmware.h"
#include "hal_avr.h"

static AvrHal hal;
static fw::Firmware firmware(hal);

int main() {
  hal.begin();
  firmware.begin();
  for (;;) firmware.poll();
}
