// softgrasp tactile board protocol, version 1 (docs/tactile-protocol.md): framing, CRC-16/CCITT-FALSE,
// message encoders and a streaming decoder. No Arduino headers: the same file builds into the sketch
// and into drivers/firmware/host_test.cpp, which a Rust test compiles with g++ to check that the board
// and the host (drivers/tactile/src/protocol.rs) agree byte for byte.
//
// Frame, multi-byte fields little-endian:
//   A5 5A | len u8 | type u8 | seq u16 | payload[len] | crc u16
// crc = CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor) over len..payload.
#ifndef SOFTGRASP_PROTOCOL_H
#define SOFTGRASP_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

namespace sgp {

static const uint8_t SYNC0 = 0xA5;
static const uint8_t SYNC1 = 0x5A;
static const uint8_t HEADER_LEN = 6;
static const uint8_t CRC_LEN = 2;
static const uint8_t MAX_PAYLOAD = 64;
static const uint8_t MAX_FRAME = HEADER_LEN + MAX_PAYLOAD + CRC_LEN;
static const uint8_t PROTOCOL_VERSION = 1;
static const uint8_t CHANNELS = 12;
static const uint8_t MAX_RATE_HZ = 100;
static const uint8_t MAX_ERROR_TEXT = 32;
static const uint16_t NO_PRESSURE = 0xFFFF;

// Frame types: host -> board below 0x80, board -> host from 0x80.
enum Kind {
  K_HELLO = 0x01,
  K_HOST_HEARTBEAT = 0x02,
  K_SET_RATE = 0x03,
  K_PUMP = 0x04,
  K_VERSION = 0x81,
  K_BOARD_HEARTBEAT = 0x82,
  K_TACTILE = 0x90,
  K_ACK = 0x91,
  K_ERROR = 0xE0
};

enum PumpAction { PUMP_DEFLATE = 0, PUMP_INFLATE = 1, PUMP_HOLD = 2 };
enum PumpStatus { STATUS_IDLE = 0, STATUS_INFLATING = 1, STATUS_DEFLATING = 2, STATUS_HOLDING = 3 };
enum AckStatus {
  ACK_OK = 0,
  ACK_MALFORMED = 1,
  ACK_UNKNOWN_TYPE = 2,
  ACK_OUT_OF_RANGE = 3,
  ACK_UNSUPPORTED_VERSION = 4,
  ACK_NO_SESSION = 5
};
enum ErrorCode { ERR_SENSOR = 1, ERR_HOST_CRC = 2, ERR_WATCHDOG = 3, ERR_OVERRUN = 4, ERR_INFLATE_CAP = 5 };

inline uint16_t crc16_update(uint16_t crc, uint8_t b) {
  crc ^= (uint16_t)b << 8;
  for (uint8_t i = 0; i < 8; i++) {
    crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  }
  return crc;
}

inline uint16_t crc16(const uint8_t* data, size_t n) {
  uint16_t crc = 0xFFFF;
  for (size_t i = 0; i < n; i++) crc = crc16_update(crc, data[i]);
  return crc;
}

inline void put16(uint8_t* p, uint16_t v) {
  p[0] = (uint8_t)(v & 0xFF);
  p[1] = (uint8_t)(v >> 8);
}

inline void put32(uint8_t* p, uint32_t v) {
  put16(p, (uint16_t)(v & 0xFFFF));
  put16(p + 2, (uint16_t)(v >> 16));
}

inline uint16_t get16(const uint8_t* p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }

// Write one frame into out (at least MAX_FRAME bytes). Returns the frame length, 0 if len is too big.
inline uint8_t encode_frame(uint8_t* out, uint8_t kind, uint16_t seq, const uint8_t* payload, uint8_t len) {
  if (len > MAX_PAYLOAD) return 0;
  out[0] = SYNC0;
  out[1] = SYNC1;
  out[2] = len;
  out[3] = kind;
  put16(out + 4, seq);
  if (len) memcpy(out + HEADER_LEN, payload, len);
  put16(out + HEADER_LEN + len, crc16(out + 2, 4 + len));
  return (uint8_t)(HEADER_LEN + len + CRC_LEN);
}

// ---- board -> host ----
inline uint8_t encode_version(uint8_t* out, uint16_t seq, uint8_t protocol, uint8_t fw_major, uint8_t fw_minor,
                              uint8_t fw_patch, uint8_t channels, uint8_t max_rate_hz, uint16_t watchdog_ms) {
  uint8_t p[8] = {protocol, fw_major, fw_minor, fw_patch, channels, max_rate_hz, 0, 0};
  put16(p + 6, watchdog_ms);
  return encode_frame(out, K_VERSION, seq, p, sizeof p);
}

inline uint8_t encode_board_heartbeat(uint8_t* out, uint16_t seq, uint32_t uptime_ms, uint8_t pump,
                                      uint8_t inflation, uint16_t pressure_pa) {
  uint8_t p[8];
  put32(p, uptime_ms);
  p[4] = pump;
  p[5] = inflation;
  put16(p + 6, pressure_pa);
  return encode_frame(out, K_BOARD_HEARTBEAT, seq, p, sizeof p);
}

inline uint8_t encode_tactile(uint8_t* out, uint16_t seq, uint32_t board_ms, uint16_t touched,
                              const uint16_t* filtered, const uint16_t* baseline) {
  uint8_t p[6 + 4 * CHANNELS];
  put32(p, board_ms);
  put16(p + 4, touched);
  for (uint8_t i = 0; i < CHANNELS; i++) {
    put16(p + 6 + 2 * i, filtered[i]);
    put16(p + 6 + 2 * (CHANNELS + i), baseline[i]);
  }
  return encode_frame(out, K_TACTILE, seq, p, sizeof p);
}

inline uint8_t encode_ack(uint8_t* out, uint16_t seq, uint16_t acked_seq, uint8_t acked_kind, uint8_t status) {
  uint8_t p[4];
  put16(p, acked_seq);
  p[2] = acked_kind;
  p[3] = status;
  return encode_frame(out, K_ACK, seq, p, sizeof p);
}

// text: printable ASCII; other bytes are left out and it is cut at MAX_ERROR_TEXT.
inline uint8_t encode_error(uint8_t* out, uint16_t seq, uint8_t code, uint16_t detail, const char* text) {
  uint8_t p[3 + MAX_ERROR_TEXT];
  p[0] = code;
  put16(p + 1, detail);
  uint8_t n = 3;
  for (const char* c = text; c && *c && n < sizeof p; c++) {
    if ((uint8_t)*c >= 0x20 && (uint8_t)*c < 0x7F) p[n++] = (uint8_t)*c;
  }
  return encode_frame(out, K_ERROR, seq, p, n);
}

// ---- host -> board (the host encodes these in Rust; host_test uses them to check agreement) ----
inline uint8_t encode_hello(uint8_t* out, uint16_t seq, uint8_t protocol, uint16_t watchdog_ms) {
  uint8_t p[3] = {protocol, 0, 0};
  put16(p + 1, watchdog_ms);
  return encode_frame(out, K_HELLO, seq, p, sizeof p);
}

inline uint8_t encode_host_heartbeat(uint8_t* out, uint16_t seq) {
  return encode_frame(out, K_HOST_HEARTBEAT, seq, 0, 0);
}

inline uint8_t encode_set_rate(uint8_t* out, uint16_t seq, uint8_t hz) {
  return encode_frame(out, K_SET_RATE, seq, &hz, 1);
}

inline uint8_t encode_pump(uint8_t* out, uint16_t seq, uint8_t action, uint16_t duration_ms, uint16_t pressure_pa) {
  uint8_t p[5];
  p[0] = action;
  put16(p + 1, duration_ms);
  put16(p + 3, pressure_pa);
  return encode_frame(out, K_PUMP, seq, p, sizeof p);
}

// Streaming decoder, the same algorithm as the Rust Decoder: skip to a sync pair; a length above
// MAX_PAYLOAD or a CRC mismatch drops only the first sync byte, so a good frame starting inside a bad one
// is still found. Usage: push(b); while (next()) { use kind(), seq(), payload(), len(); }
class Decoder {
 public:
  Decoder() : n_(0), kind_(0), seq_(0), len_(0), frames_(0), corrupt_(0), garbage_(0) {}

  void push(uint8_t b) {
    // The buffer never holds a full frame unparsed (next() runs after every push), so it cannot overflow;
    // the check only guards against a caller that forgets next().
    if (n_ < sizeof buf_) buf_[n_++] = b;
  }

  bool next() {
    for (;;) {
      uint8_t skip = 0;
      while (skip < n_ && !(buf_[skip] == SYNC0 && (skip + 1 >= n_ || buf_[skip + 1] == SYNC1))) skip++;
      if (skip) {
        garbage_ += skip;
        drop(skip);
      }
      if (n_ < HEADER_LEN) return false;
      uint8_t len = buf_[2];
      if (len > MAX_PAYLOAD) {
        corrupt_++;
        drop(1);
        continue;
      }
      uint8_t total = (uint8_t)(HEADER_LEN + len + CRC_LEN);
      if (n_ < total) return false;
      uint16_t want = crc16(buf_ + 2, 4 + len);
      if (want != get16(buf_ + total - 2)) {
        corrupt_++;
        drop(1);
        continue;
      }
      kind_ = buf_[3];
      seq_ = get16(buf_ + 4);
      len_ = len;
      memcpy(payload_, buf_ + HEADER_LEN, len);
      frames_++;
      drop(total);
      return true;
    }
  }

  uint8_t kind() const { return kind_; }
  uint16_t seq() const { return seq_; }
  uint8_t len() const { return len_; }
  const uint8_t* payload() const { return payload_; }
  uint32_t frames() const { return frames_; }
  uint32_t corrupt() const { return corrupt_; }
  uint32_t garbage() const { return garbage_; }

 private:
  void drop(uint8_t k) {
    memmove(buf_, buf_ + k, n_ - k);
    n_ = (uint8_t)(n_ - k);
  }

  uint8_t buf_[MAX_FRAME];
  uint8_t n_;
  uint8_t payload_[MAX_PAYLOAD];
  uint8_t kind_;
  uint16_t seq_;
  uint8_t len_;
  uint32_t frames_;
  uint32_t corrupt_;
  uint32_t garbage_;
};

}  // namespace sgp

#endif
