// The tactile board's behaviour, independent of the hardware: session (Hello/Version), streaming at the
// configured rate, heartbeats, pump control with duration, pressure target and an inflation cap, and the
// host watchdog that deflates the gripper when the host goes quiet. The sketch runs it on an Arduino
// (ArduinoHal in softgrasp_tactile.ino); host_test.cpp runs the very same code on a pseudo-terminal.
//
// Hal must provide:
//   uint32_t millis(); uint32_t micros();
//   int read_byte();                      // -1 when nothing is waiting
//   void write(const uint8_t* b, uint8_t n);
//   uint8_t read_sensor(uint16_t* filtered, uint16_t* baseline, uint16_t* touched); // 0 = ok, else I2C status
//   void set_pump(bool on); void set_valve_open(bool open);
//   uint16_t pressure_pa();               // sgp::NO_PRESSURE without a sensor
#ifndef SOFTGRASP_BOARD_LOGIC_H
#define SOFTGRASP_BOARD_LOGIC_H

#include "protocol.h"

namespace sgp {

static const uint8_t FW_MAJOR = 1;
static const uint8_t FW_MINOR = 0;
static const uint8_t FW_PATCH = 0;
static const uint16_t DEFAULT_WATCHDOG_MS = 500;
static const uint16_t MIN_WATCHDOG_MS = 100;
static const uint16_t MAX_WATCHDOG_MS = 10000;
static const uint16_t HEARTBEAT_MS = 50;
// Without a pressure sensor the inflation is estimated from pump time: these are the times to go from
// empty to full and back for the paper's gripper with a small diaphragm pump (adjust to your pump).
static const uint16_t FULL_INFLATE_MS = 1500;
static const uint16_t FULL_DEFLATE_MS = 1000;
// A pump running longer than this without a new command stops and holds (protects the silicone).
static const uint16_t MAX_INFLATE_MS = 4000;
static const uint16_t ERROR_REPORT_MIN_MS = 1000;

template <class Hal>
class Board {
 public:
  explicit Board(Hal& hal)
      : hal_(hal),
        session_(false),
        watchdog_ms_(DEFAULT_WATCHDOG_MS),
        last_host_ms_(0),
        rate_hz_(0),
        period_us_(0),
        next_sample_us_(0),
        next_heartbeat_ms_(0),
        status_(STATUS_IDLE),
        pump_since_ms_(0),
        pump_until_ms_(0),
        timed_(false),
        target_pa_(0),
        inflation_(0),
        last_update_ms_(0),
        reported_crc_errors_(0),
        last_error_ms_(0) {
    memset(seq_, 0, sizeof seq_);
  }

  void begin() {
    uint32_t now = hal_.millis();
    last_update_ms_ = now;
    next_heartbeat_ms_ = now;
    apply(STATUS_IDLE, now);
  }

  // Call as often as possible from loop().
  void poll() {
    int c;
    // Bounded so a flood of bytes cannot starve the watchdog and the pump timing.
    for (uint8_t i = 0; i < 64 && (c = hal_.read_byte()) >= 0; i++) {
      dec_.push((uint8_t)c);
      while (dec_.next()) handle(hal_.millis());
    }
    uint32_t now = hal_.millis();
    if (session_ && (uint32_t)(now - last_host_ms_) > watchdog_ms_) {
      // The host is gone: stop streaming and deflate. A new Hello opens a new session.
      session_ = false;
      set_rate(0);
      start_pump(PUMP_DEFLATE, 0, 0, now);
      send_error(ERR_WATCHDOG, (uint16_t)min32(now - last_host_ms_, 0xFFFF), "host heartbeat lost: deflated");
    }
    update_pump(now);
    if (dec_.corrupt() != reported_crc_errors_ && (uint32_t)(now - last_error_ms_) >= ERROR_REPORT_MIN_MS) {
      reported_crc_errors_ = dec_.corrupt();
      send_error(ERR_HOST_CRC, (uint16_t)min32(reported_crc_errors_, 0xFFFF), "host frame failed CRC");
    }
    if ((int32_t)(now - next_heartbeat_ms_) >= 0) {
      send_heartbeat(now);
      next_heartbeat_ms_ = now + HEARTBEAT_MS;
    }
    if (rate_hz_ > 0) {
      uint32_t us = hal_.micros();
      if ((int32_t)(us - next_sample_us_) >= 0) {
        sample(now);
        next_sample_us_ += period_us_;
        // Fell more than two periods behind: skip ahead rather than burst, and say so.
        if ((int32_t)(us - next_sample_us_) > (int32_t)(2 * period_us_)) {
          uint32_t behind = (us - next_sample_us_) / period_us_;
          next_sample_us_ = us + period_us_;
          send_error(ERR_OVERRUN, (uint16_t)min32(behind, 0xFFFF), "sample rate not held");
        }
      }
    }
  }

  // For host_test: what the pins are doing.
  uint8_t status() const { return status_; }
  bool in_session() const { return session_; }

 private:
  static uint32_t min32(uint32_t a, uint32_t b) { return a < b ? a : b; }

  uint16_t next_seq(uint8_t kind) {
    uint8_t i = kind == K_VERSION ? 0 : kind == K_BOARD_HEARTBEAT ? 1 : kind == K_TACTILE ? 2 : kind == K_ACK ? 3 : 4;
    return seq_[i]++;
  }

  void send(uint8_t n) {
    if (n) hal_.write(out_, n);
  }

  void send_ack(uint16_t seq, uint8_t kind, uint8_t status) {
    send(encode_ack(out_, next_seq(K_ACK), seq, kind, status));
  }

  void send_error(uint8_t code, uint16_t detail, const char* text) {
    last_error_ms_ = hal_.millis();
    send(encode_error(out_, next_seq(K_ERROR), code, detail, text));
  }

  void send_heartbeat(uint32_t now) {
    uint8_t infl = (uint8_t)(inflation_ >> 8);
    send(encode_board_heartbeat(out_, next_seq(K_BOARD_HEARTBEAT), now, status_, infl, hal_.pressure_pa()));
  }

  void sample(uint32_t now) {
    uint16_t filtered[CHANNELS];
    uint16_t baseline[CHANNELS];
    uint16_t touched = 0;
    uint8_t err = hal_.read_sensor(filtered, baseline, &touched);
    if (err) {
      if ((uint32_t)(now - last_error_ms_) >= ERROR_REPORT_MIN_MS) send_error(ERR_SENSOR, err, "MPR121 read failed");
      return;
    }
    send(encode_tactile(out_, next_seq(K_TACTILE), now, touched, filtered, baseline));
  }

  void set_rate(uint8_t hz) {
    rate_hz_ = hz;
    if (hz) {
      period_us_ = 1000000UL / hz;
      next_sample_us_ = hal_.micros();
    }
  }

  void handle(uint32_t now) {
    const uint8_t* p = dec_.payload();
    uint8_t len = dec_.len();
    uint8_t kind = dec_.kind();
    uint16_t seq = dec_.seq();
    // Any valid host frame proves the host alive.
    last_host_ms_ = now;
    switch (kind) {
      case K_HELLO: {
        if (len != 3) return send_ack(seq, kind, ACK_MALFORMED);
        uint16_t wd = get16(p + 1);
        if (wd == 0) wd = DEFAULT_WATCHDOG_MS;
        if (wd < MIN_WATCHDOG_MS) wd = MIN_WATCHDOG_MS;
        if (wd > MAX_WATCHDOG_MS) wd = MAX_WATCHDOG_MS;
        if (p[0] == PROTOCOL_VERSION) {
          session_ = true;
          watchdog_ms_ = wd;
        }
        // Version is the answer either way: the host decides what to do with a mismatch.
        send(encode_version(out_, next_seq(K_VERSION), PROTOCOL_VERSION, FW_MAJOR, FW_MINOR, FW_PATCH, CHANNELS,
                            MAX_RATE_HZ, watchdog_ms_));
        return;
      }
      case K_HOST_HEARTBEAT:
        return;
      case K_SET_RATE:
        if (len != 1) return send_ack(seq, kind, ACK_MALFORMED);
        if (!session_) return send_ack(seq, kind, ACK_NO_SESSION);
        if (p[0] > MAX_RATE_HZ) return send_ack(seq, kind, ACK_OUT_OF_RANGE);
        set_rate(p[0]);
        return send_ack(seq, kind, ACK_OK);
      case K_PUMP:
        if (len != 5 || p[0] > PUMP_HOLD) return send_ack(seq, kind, ACK_MALFORMED);
        if (!session_) return send_ack(seq, kind, ACK_NO_SESSION);
        start_pump(p[0], get16(p + 1), get16(p + 3), now);
        send_ack(seq, kind, ACK_OK);
        // The new state at once, not at the next 50 ms heartbeat.
        send_heartbeat(now);
        return;
      default:
        return send_ack(seq, kind, ACK_UNKNOWN_TYPE);
    }
  }

  void start_pump(uint8_t action, uint16_t duration_ms, uint16_t pressure_pa, uint32_t now) {
    update_pump(now);
    timed_ = duration_ms != 0;
    pump_until_ms_ = now + duration_ms;
    pump_since_ms_ = now;
    target_pa_ = pressure_pa;
    apply(action == PUMP_INFLATE ? STATUS_INFLATING : action == PUMP_DEFLATE ? STATUS_DEFLATING : STATUS_HOLDING,
          now);
  }

  void apply(uint8_t status, uint32_t now) {
    status_ = status;
    pump_since_ms_ = now;
    hal_.set_pump(status == STATUS_INFLATING);
    // Vent open while deflating and at rest; closed to inflate or hold.
    hal_.set_valve_open(status == STATUS_DEFLATING || status == STATUS_IDLE);
  }

  void update_pump(uint32_t now) {
    uint32_t dt = now - last_update_ms_;
    last_update_ms_ = now;
    // inflation_ is 0..65535 (8.8 fixed point of the 0..255 reported value).
    if (status_ == STATUS_INFLATING) {
      uint32_t up = dt * 65535UL / FULL_INFLATE_MS;
      inflation_ = (uint16_t)min32((uint32_t)inflation_ + up, 65535);
    } else if (status_ == STATUS_DEFLATING || status_ == STATUS_IDLE) {
      uint32_t down = dt * 65535UL / FULL_DEFLATE_MS;
      inflation_ = down >= inflation_ ? 0 : (uint16_t)(inflation_ - down);
    }
    if (status_ == STATUS_INFLATING) {
      uint16_t pa = hal_.pressure_pa();
      if (timed_ && (int32_t)(now - pump_until_ms_) >= 0) {
        apply(STATUS_HOLDING, now);
      } else if (target_pa_ != 0 && pa != NO_PRESSURE && pa >= target_pa_) {
        apply(STATUS_HOLDING, now);
      } else if ((uint32_t)(now - pump_since_ms_) >= MAX_INFLATE_MS) {
        apply(STATUS_HOLDING, now);
        send_error(ERR_INFLATE_CAP, MAX_INFLATE_MS, "inflation cap reached: holding");
      }
    } else if (status_ == STATUS_DEFLATING) {
      if ((timed_ && (int32_t)(now - pump_until_ms_) >= 0) || (!timed_ && inflation_ == 0)) {
        apply(STATUS_IDLE, now);
      }
    }
  }

  Hal& hal_;
  Decoder dec_;
  uint8_t out_[MAX_FRAME];
  uint16_t seq_[5];
  bool session_;
  uint16_t watchdog_ms_;
  uint32_t last_host_ms_;
  uint8_t rate_hz_;
  uint32_t period_us_;
  uint32_t next_sample_us_;
  uint32_t next_heartbeat_ms_;
  uint8_t status_;
  uint32_t pump_since_ms_;
  uint32_t pump_until_ms_;
  bool timed_;
  uint16_t target_pa_;
  uint16_t inflation_;
  uint32_t last_update_ms_;
  uint32_t reported_crc_errors_;
  uint32_t last_error_ms_;
};

}  // namespace sgp

#endif
