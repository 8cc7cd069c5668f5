// Serial protocol of the STEMbot Nano: COBS framing, CRC-16/CCITT-FALSE, message layouts.
// C++ twin of services/bridge/protocol.py; docs/serial-protocol.md is the specification.
// No heap, no I/O: the parser works on a fixed buffer so it fits the ATmega328P's 2 KiB of RAM.
#pragma once
#include <stdint.h>
#include <stddef.h>

namespace proto {

const uint8_t kProtocolVersion = 1;
const uint8_t kMaxBody = 40;
const uint8_t kMaxPacket = 3 + kMaxBody + 2;          // type seq len | body | crc
const uint8_t kMaxFrame = kMaxPacket + kMaxPacket / 254 + 1;  // longest COBS block
const uint16_t kTofInvalid = 0xFFFF;

// Host -> Nano
const uint8_t kHello = 0x01, kHeartbeat = 0x02, kAction = 0x03, kStop = 0x04, kEStop = 0x05,
              kSetParams = 0x06, kQueryAction = 0x07;
// Nano -> host
const uint8_t kHelloReply = 0x81, kAck = 0x82, kActionEvent = 0x83, kTof = 0x84, kState = 0x85,
              kFault = 0x86;

enum Primitive : uint8_t { STOP = 0, UP = 1, DOWN = 2, LEFT = 3, RIGHT = 4, PITCH_OUT = 5, PITCH_IN = 6 };
enum AckCode : uint8_t { ACK_OK = 0, ACK_DUPLICATE = 1, ACK_BUSY = 2, ACK_ESTOP = 3, ACK_BAD_ARG = 4,
                         ACK_UNKNOWN_TYPE = 5 };
enum ActionState : uint8_t { AS_UNKNOWN = 0, AS_RUNNING = 1, AS_DONE = 2, AS_FAILED = 3 };
enum FailReason : uint8_t { FR_NONE = 0, FR_STOPPED = 1, FR_ESTOP = 2, FR_WATCHDOG = 3, FR_TOF_LOST = 4,
                            FR_STALL = 5 };
enum Mode : uint8_t { MODE_IDLE = 0, MODE_ACTION = 1, MODE_ESTOP = 2, MODE_WATCHDOG = 3 };
enum FaultCode : uint8_t { FAULT_WATCHDOG = 1, FAULT_TOF_INVALID = 2, FAULT_ESTOP = 3, FAULT_STALL = 4,
                           FAULT_BOOT = 5, FAULT_TOF_IMPLAUSIBLE = 6 };
enum StateFlags : uint8_t { SF_PID_ACTIVE = 1, SF_TOF_VALID = 2, SF_PID_SATURATED = 4, SF_ESTOP_LATCHED = 8,
                            SF_TOF_HELD = 16 };

uint16_t crc16(const uint8_t* data, size_t n, uint16_t crc = 0xFFFF);

// COBS encode n bytes into out (room for n + n/254 + 1); returns the encoded length.
size_t cobs_encode(const uint8_t* in, size_t n, uint8_t* out);
// COBS decode a block (no delimiter) into out (room for n); returns length, or -1 if malformed.
int cobs_decode(const uint8_t* in, size_t n, uint8_t* out);

// Builds one wire frame (0x00 COBS(packet) 0x00) into out; returns its length (0 if body too long).
// out must hold kMaxFrame + 2 bytes.
size_t encode_frame(uint8_t type, uint8_t seq, const uint8_t* body, uint8_t len, uint8_t* out);

struct Packet {
  uint8_t type;
  uint8_t seq;
  uint8_t len;
  uint8_t body[kMaxBody];
};

struct ParserStats {
  uint16_t frames;
  uint16_t bad_frames;
  uint16_t overflows;
};

// Incremental frame parser. feed() one byte; it returns true when `out` holds a packet whose
// COBS block, length field and CRC all check out. Never holds more than kMaxFrame bytes.
class Parser {
 public:
  Parser() : n_(0), discarding_(false) { stats.frames = stats.bad_frames = stats.overflows = 0; }
  bool feed(uint8_t byte, Packet& out);
  ParserStats stats;

 private:
  uint8_t buf_[kMaxFrame];
  uint8_t n_;
  bool discarding_;
};

// Little-endian field access (AVR and x86 are both little endian, but we do not rely on it).
inline uint16_t get_u16(const uint8_t* p) { return (uint16_t)p[0] | ((uint16_t)p[1] << 8); }
inline uint32_t get_u32(const uint8_t* p) {
  return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
float get_f32(const uint8_t* p);
inline void put_u16(uint8_t* p, uint16_t v) { p[0] = v & 0xFF; p[1] = v >> 8; }
inline void put_u32(uint8_t* p, uint32_t v) {
  p[0] = v & 0xFF; p[1] = (v >> 8) & 0xFF; p[2] = (v >> 16) & 0xFF; p[3] = (v >> 24) & 0xFF;
}
void put_f32(uint8_t* p, float v);

// Body sizes of the known types (0 for unknown types is ambiguous: use is_known()).
bool is_host_type(uint8_t type);
uint8_t body_size(uint8_t type);

}  // namespace proto
