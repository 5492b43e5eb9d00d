// softgrasp tactile board firmware: an MPR121 (12 capacitive electrodes of the soft gripper) on I2C, a
// pump driver pin and a vent valve pin, speaking the framed protocol of docs/tactile-protocol.md over USB
// serial at 115200 baud. Board: Arduino Uno / Nano (ATmega328P) or any Arduino core with Wire.
//
// All behaviour (session, streaming, heartbeats, pump timing, the host watchdog that deflates) lives in
// board_logic.h, which host_test.cpp also runs on a PC; this file is only the hardware layer.
#include <Arduino.h>
#include <Wire.h>

#include "board_logic.h"

// ---- wiring (change to match your board) ----
static const uint8_t MPR121_ADDR = 0x5A;  // ADDR pin to GND
static const uint8_t PUMP_PIN = 5;        // gate of the pump's MOSFET, HIGH = pump on
static const uint8_t VALVE_PIN = 6;       // vent solenoid, HIGH = vent open (gripper deflates)
// Define PRESSURE_PIN to an analog pin with a pressure sensor (e.g. MPX5050: 0.2..4.7 V = 0..50 kPa).
// #define PRESSURE_PIN A0

// MPR121 registers (datasheet rev. 4).
static const uint8_t REG_TOUCH_STATUS = 0x00;  // 2 bytes, bits 0..11
static const uint8_t REG_FILTERED = 0x04;      // 0x04..0x1D, 10-bit LSB first; we use electrodes 0..11
static const uint8_t REG_BASELINE = 0x1E;      // 0x1E..0x2A, 8-bit (upper bits of the 10-bit baseline)
static const uint8_t REG_MHDR = 0x2B;
static const uint8_t REG_TOUCH_TH0 = 0x41;     // touch / release thresholds interleaved, electrode i at 0x41+2i
static const uint8_t REG_DEBOUNCE = 0x5B;
static const uint8_t REG_CONFIG1 = 0x5C;
static const uint8_t REG_CONFIG2 = 0x5D;
static const uint8_t REG_ECR = 0x5E;
static const uint8_t REG_SOFT_RESET = 0x80;
static const uint8_t TOUCH_THRESHOLD = 12;
static const uint8_t RELEASE_THRESHOLD = 6;

static uint8_t mpr_write(uint8_t reg, uint8_t value) {
  Wire.beginTransmission(MPR121_ADDR);
  Wire.write(reg);
  Wire.write(value);
  return Wire.endTransmission();
}

// Read n bytes from reg (n <= 32: the AVR Wire buffer). Returns 0 or the Wire status.
static uint8_t mpr_read(uint8_t reg, uint8_t* buf, uint8_t n) {
  Wire.beginTransmission(MPR121_ADDR);
  Wire.write(reg);
  uint8_t st = Wire.endTransmission(false);  // repeated start
  if (st) return st;
  if (Wire.requestFrom(MPR121_ADDR, n) != n) return 4;
  for (uint8_t i = 0; i < n; i++) buf[i] = Wire.read();
  return 0;
}

static uint8_t mpr_setup() {
  uint8_t st = mpr_write(REG_SOFT_RESET, 0x63);
  if (st) return st;
  delay(1);
  mpr_write(REG_ECR, 0x00);  // stop mode: registers are writable only while stopped
  for (uint8_t i = 0; i < 12; i++) {
    mpr_write(REG_TOUCH_TH0 + 2 * i, TOUCH_THRESHOLD);
    mpr_write(REG_TOUCH_TH0 + 2 * i + 1, RELEASE_THRESHOLD);
  }
  // Baseline filter (rising, falling, touched), values of the MPR121 quick-start application note AN3944.
  static const uint8_t filter[] = {0x01, 0x01, 0x0E, 0x00, 0x01, 0x05, 0x01, 0x00, 0x00, 0x00, 0x00};
  for (uint8_t i = 0; i < sizeof filter; i++) mpr_write(REG_MHDR + i, filter[i]);
  mpr_write(REG_DEBOUNCE, 0x00);
  mpr_write(REG_CONFIG1, 0x10);  // FFI 6 samples, 16 uA charge current
  mpr_write(REG_CONFIG2, 0x20);  // 0.5 us charge time, 4 samples second filter, 1 ms period
  // Run: baseline tracking on, initial baseline from the first reading (CL=10), electrodes 0..11.
  return mpr_write(REG_ECR, 0x8C);
}

struct ArduinoHal {
  uint32_t millis() { return ::millis(); }
  uint32_t micros() { return ::micros(); }
  int read_byte() { return Serial.read(); }
  void write(const uint8_t* b, uint8_t n) { Serial.write(b, n); }

  uint8_t read_sensor(uint16_t* filtered, uint16_t* baseline, uint16_t* touched) {
    uint8_t buf[24];
    uint8_t st = mpr_read(REG_TOUCH_STATUS, buf, 2);
    if (st) return st;
    *touched = (uint16_t)(buf[0] | ((uint16_t)buf[1] << 8)) & 0x0FFF;
    st = mpr_read(REG_FILTERED, buf, 24);
    if (st) return st;
    for (uint8_t i = 0; i < 12; i++) filtered[i] = (uint16_t)(buf[2 * i] | ((uint16_t)buf[2 * i + 1] << 8)) & 0x03FF;
    st = mpr_read(REG_BASELINE, buf, 12);
    if (st) return st;
    // The baseline register holds the upper 8 of 10 bits: shift so it is in the same counts as filtered.
    for (uint8_t i = 0; i < 12; i++) baseline[i] = (uint16_t)buf[i] << 2;
    return 0;
  }

  void set_pump(bool on) { digitalWrite(PUMP_PIN, on ? HIGH : LOW); }
  void set_valve_open(bool open) { digitalWrite(VALVE_PIN, open ? HIGH : LOW); }

  uint16_t pressure_pa() {
#ifdef PRESSURE_PIN
    // MPX5050: Vout = Vs (0.018 P/kPa + 0.04); 10-bit ADC at Vs.
    long counts = analogRead(PRESSURE_PIN);
    long pa = (counts * 1000L / 1023L - 40L) * 1000L / 18L;
    return pa < 0 ? 0 : (pa > 65534 ? 65534 : (uint16_t)pa);
#else
    return sgp::NO_PRESSURE;
#endif
  }
};

static ArduinoHal hal;
static sgp::Board<ArduinoHal> board(hal);

void setup() {
  // Pump off and vent open before anything else: a reset must never leave the gripper inflating.
  pinMode(PUMP_PIN, OUTPUT);
  digitalWrite(PUMP_PIN, LOW);
  pinMode(VALVE_PIN, OUTPUT);
  digitalWrite(VALVE_PIN, HIGH);
  Serial.begin(115200);
  Wire.begin();
  Wire.setClock(400000);
  mpr_setup();  // a missing sensor shows up as ERR_SENSOR reports once streaming starts
  board.begin();
}

void loop() { board.poll(); }
