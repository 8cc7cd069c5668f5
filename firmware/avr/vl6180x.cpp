#include "vl6180x.h"
#include <avr/io.h>

namespace {

const uint8_t kAddr = 0x29;
const uint16_t kSpinLimit = 2000;  // ~1 ms at 400 kHz: a stuck bus must not freeze the PID loop
const uint32_t kStaleMs = 50;      // no fresh sample for this long -> no reading

bool wait_twint() {
  for (uint16_t i = 0; i < kSpinLimit; ++i)
    if (TWCR & (1 << TWINT)) return true;
  return false;
}

bool start(uint8_t addr_rw) {
  TWCR = (1 << TWINT) | (1 << TWSTA) | (1 << TWEN);
  if (!wait_twint()) return false;
  TWDR = addr_rw;
  TWCR = (1 << TWINT) | (1 << TWEN);
  if (!wait_twint()) return false;
  uint8_t st = TWSR & 0xF8;
  return st == 0x18 || st == 0x40;  // SLA+W ack / SLA+R ack
}

void stop() { TWCR = (1 << TWINT) | (1 << TWSTO) | (1 << TWEN); }

bool write_byte(uint8_t b) {
  TWDR = b;
  TWCR = (1 << TWINT) | (1 << TWEN);
  return wait_twint() && (TWSR & 0xF8) == 0x28;
}

bool write_reg(uint16_t reg, uint8_t v) {
  bool ok = start(kAddr << 1) && write_byte(reg >> 8) && write_byte(reg & 0xFF) && write_byte(v);
  stop();
  return ok;
}

bool read_reg(uint16_t reg, uint8_t& v) {
  bool ok = start(kAddr << 1) && write_byte(reg >> 8) && write_byte(reg & 0xFF) && start((kAddr << 1) | 1);
  if (ok) {
    TWCR = (1 << TWINT) | (1 << TWEN);  // read one byte, NACK
    ok = wait_twint();
    v = TWDR;
  }
  stop();
  return ok;
}

struct RegVal {
  uint16_t reg;
  uint8_t val;
};

// ST AN4545 "mandatory private register settings", then the recommended public ones.
const RegVal kInit[] = {
    {0x0207, 0x01}, {0x0208, 0x01}, {0x0096, 0x00}, {0x0097, 0xfd}, {0x00e3, 0x00}, {0x00e4, 0x04},
    {0x00e5, 0x02}, {0x00e6, 0x01}, {0x00e7, 0x03}, {0x00f5, 0x02}, {0x00d9, 0x05}, {0x00db, 0xce},
    {0x00dc, 0x03}, {0x00dd, 0xf8}, {0x009f, 0x00}, {0x00a3, 0x3c}, {0x00b7, 0x00}, {0x00bb, 0x3c},
    {0x00b2, 0x09}, {0x00ca, 0x09}, {0x0198, 0x01}, {0x01b0, 0x17}, {0x01ad, 0x00}, {0x00ff, 0x05},
    {0x0100, 0x05}, {0x0199, 0x05}, {0x01a6, 0x1b}, {0x01ac, 0x3e}, {0x01a7, 0x1f}, {0x0030, 0x00},
    {0x0011, 0x10}, {0x010a, 0x30}, {0x003f, 0x46}, {0x0031, 0xff}, {0x0040, 0x63}, {0x002e, 0x01},
    {0x003e, 0x31}, {0x0014, 0x04},
    // Ours: 10 ms between measurements (fastest), 7 ms max convergence so a sample fits in it.
    {0x001b, 0x00}, {0x001c, 0x07},
};

uint16_t last_ = 0xFFFF;
uint32_t last_ms_ = 0;

}  // namespace

namespace vl6180x {

bool begin() {
  TWSR = 0;
  TWBR = 12;  // 400 kHz at 16 MHz
  TWCR = (1 << TWEN);
  uint8_t id = 0, fresh = 0;
  if (!read_reg(0x000, id) || id != 0xB4) return false;  // IDENTIFICATION__MODEL_ID
  read_reg(0x016, fresh);                                 // SYSTEM__FRESH_OUT_OF_RESET
  if (fresh & 1) {
    for (uint8_t i = 0; i < sizeof(kInit) / sizeof(kInit[0]); ++i) write_reg(kInit[i].reg, kInit[i].val);
    write_reg(0x016, 0x00);
  }
  write_reg(0x015, 0x07);         // clear interrupts
  return write_reg(0x018, 0x03);  // SYSRANGE__START: continuous mode
}

uint16_t read_01mm(uint32_t now_ms) {
  uint8_t gpio = 0;
  if (read_reg(0x04F, gpio) && (gpio & 0x07) == 0x04) {  // new range sample ready
    uint8_t range = 0, status = 0;
    bool ok = read_reg(0x062, range) && read_reg(0x04D, status);
    write_reg(0x015, 0x07);
    last_ = (ok && (status >> 4) == 0) ? (uint16_t)range * 10u : 0xFFFF;
    last_ms_ = now_ms;
  }
  if ((uint32_t)(now_ms - last_ms_) > kStaleMs) return 0xFFFF;
  return last_;
}

}  // namespace vl6180x
