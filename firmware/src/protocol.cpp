#include "protocol.h"
#include <string.h>

namespace proto {

uint16_t crc16(const uint8_t* data, size_t n, uint16_t crc) {
  // Bitwise CRC-16/CCITT-FALSE: no 512-byte table, which would not fit the Nano's RAM budget.
  for (size_t i = 0; i < n; ++i) {
    crc ^= (uint16_t)data[i] << 8;
    for (uint8_t b = 0; b < 8; ++b) crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  }
  return crc;
}

size_t cobs_encode(const uint8_t* in, size_t n, uint8_t* out) {
  size_t code_idx = 0, o = 1;
  uint8_t code = 1;
  for (size_t i = 0; i < n; ++i) {
    if (in[i] == 0) {
      out[code_idx] = code;
      code_idx = o++;
      code = 1;
    } else {
      out[o++] = in[i];
      if (++code == 0xFF) {
        out[code_idx] = code;
        code_idx = o++;
        code = 1;
      }
    }
  }
  out[code_idx] = code;
  return o;
}

int cobs_decode(const uint8_t* in, size_t n, uint8_t* out) {
  size_t i = 0, o = 0;
  while (i < n) {
    uint8_t code = in[i];
    if (code == 0) return -1;
    size_t end = i + code;
    if (end > n) return -1;
    for (size_t j = i + 1; j < end; ++j) {
      if (in[j] == 0) return -1;
      out[o++] = in[j];
    }
    i = end;
    if (code != 0xFF && i < n) out[o++] = 0;
  }
  return (int)o;
}

size_t encode_frame(uint8_t type, uint8_t seq, const uint8_t* body, uint8_t len, uint8_t* out) {
  if (len > kMaxBody) return 0;
  uint8_t pkt[kMaxPacket];
  pkt[0] = type;
  pkt[1] = seq;
  pkt[2] = len;
  if (len) memcpy(pkt + 3, body, len);
  put_u16(pkt + 3 + len, crc16(pkt, 3 + len));
  out[0] = 0;
  size_t n = cobs_encode(pkt, 5 + len, out + 1);
  out[1 + n] = 0;
  return n + 2;
}

bool Parser::feed(uint8_t byte, Packet& out) {
  if (byte != 0) {
    if (discarding_) return false;
    if (n_ >= kMaxFrame) {  // no delimiter for longer than any frame: drop until the next one
      stats.overflows++;
      n_ = 0;
      discarding_ = true;
      return false;
    }
    buf_[n_++] = byte;
    return false;
  }
  if (discarding_) {
    discarding_ = false;
    n_ = 0;
    return false;
  }
  if (n_ == 0) return false;  // empty frame between two delimiters
  uint8_t pkt[kMaxFrame];
  int len = cobs_decode(buf_, n_, pkt);
  n_ = 0;
  if (len < 5 || len > kMaxPacket || pkt[2] != len - 5 ||
      get_u16(pkt + len - 2) != crc16(pkt, len - 2)) {
    stats.bad_frames++;
    return false;
  }
  out.type = pkt[0];
  out.seq = pkt[1];
  out.len = pkt[2];
  memcpy(out.body, pkt + 3, out.len);
  stats.frames++;
  return true;
}

float get_f32(const uint8_t* p) {
  uint32_t u = get_u32(p);
  float f;
  memcpy(&f, &u, 4);
  return f;
}

void put_f32(uint8_t* p, float v) {
  uint32_t u;
  memcpy(&u, &v, 4);
  put_u32(p, u);
}

bool is_host_type(uint8_t type) { return type >= kHello && type <= kQueryAction; }

uint8_t body_size(uint8_t type) {
  switch (type) {
    case kHello: return 5;
    case kHeartbeat: return 4;
    case kAction: return 9;
    case kStop: return 0;
    case kEStop: return 1;
    case kSetParams: return 17;
    case kQueryAction: return 4;
    case kHelloReply: return 12;
    case kAck: return 7;
    case kActionEvent: return 8;
    case kTof: return 7;
    case kState: return 32;
    case kFault: return 7;
    default: return 0;
  }
}

}  // namespace proto
