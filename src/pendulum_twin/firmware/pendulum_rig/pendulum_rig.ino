// pendulum-rig: the cart-pendulum rig's ESP32 firmware (the pendulum-twin project's own).
//
// A thin layer: the board's pins, I2C, encoder and serial port given to the portable core
// (src/rig_core.cpp: commands, drive scheduler, sampler, safety), one pass of it per
// loop().  Nothing blocks: samples keep coming during a pulse, a command line is taken
// the moment it arrives.  Protocol, flashing, safeties and the way back to the course
// firmware: docs/firmware.md.
//
// Wiring (as the course's ESP32_Lab_code.ino): H-bridge ENA on GPIO 15, IN1 on 2, IN2 on
// 4; the encoder's CLK on 18, DT on 19 (half quadrature); the MMA8452Q on the default
// I2C pins (SDA 21, SCL 22) at address 0x1C.  Libraries: ESP32Encoder (Kevin
// Harrington), Wire (with the ESP32 board package).
#include <Arduino.h>
#include <ESP32Encoder.h>
#include <Wire.h>

#include "src/rig_core.h"

#ifndef RIG_BAUD
#define RIG_BAUD 115200  // 200 samples a second need 230400 or more (docs/firmware.md)
#endif

const int ENA = 15;
const int IN1 = 2;
const int IN2 = 4;
const int ENCODER_CLK = 18;
const int ENCODER_DT = 19;
const uint8_t ACCEL_ADDRESS = 0x1C;
const uint32_t PWM_HZ = 20000;  // above hearing; the motor's current is smooth at it
const uint8_t PWM_BITS = 10;

ESP32Encoder encoder;

// The board as the core sees it.
class BoardHardware : public rig::Hardware {
 public:
  int readByte() override { return Serial.available() > 0 ? Serial.read() : -1; }

  int32_t encoder() override { return (int32_t)::encoder.getCount(); }

  void accel(int32_t xyz[3]) override {
    // status, then x, y, z as 12-bit left-justified pairs; a failed read keeps the buffer
    // (as the course firmware, which prints what its buffer held)
    Wire.beginTransmission(ACCEL_ADDRESS);
    Wire.write((uint8_t)0x00);
    if (Wire.endTransmission(false) == 0 && Wire.requestFrom((int)ACCEL_ADDRESS, 7) == 7) {
      for (int k = 0; k < 7; ++k) data_[k] = Wire.read();
    }
    for (int k = 0; k < 3; ++k) {
      int32_t v = ((int32_t)data_[1 + 2 * k] * 256 + data_[2 + 2 * k]) / 16;
      xyz[k] = v > 2047 ? v - 4096 : v;
    }
  }

  void bridge(rig::Bridge mode, int16_t duty) override {
    // drive: the PWM on the input of the direction, the other LOW (drive/brake PWM, so the
    // mean voltage is duty x supply); brake: both LOW with ENA HIGH (the terminals
    // shorted, as the course firmware between pulses); coast: ENA LOW (terminals open)
    uint32_t level = (uint32_t)(duty < 0 ? -duty : duty) * (1u << PWM_BITS) / rig::FULL_DUTY;
    digitalWrite(ENA, mode == rig::COAST ? LOW : HIGH);
    pwm(IN1, mode == rig::DRIVE && duty < 0 ? level : 0);  // IN1 HIGH: towards -x, the rig's left
    pwm(IN2, mode == rig::DRIVE && duty > 0 ? level : 0);
  }

  bool write(const char* text, size_t n) override {
    // never block the loop: a line the transmit buffer cannot take now is dropped (counted
    // by the core, in its version line)
    if ((size_t)Serial.availableForWrite() < n) return false;
    Serial.write((const uint8_t*)text, n);
    return true;
  }

  static void setupPwm() {
#if defined(ESP_ARDUINO_VERSION_MAJOR) && ESP_ARDUINO_VERSION_MAJOR >= 3
    ledcAttach(IN1, PWM_HZ, PWM_BITS);
    ledcAttach(IN2, PWM_HZ, PWM_BITS);
#else
    ledcSetup(0, PWM_HZ, PWM_BITS);
    ledcSetup(1, PWM_HZ, PWM_BITS);
    ledcAttachPin(IN1, 0);
    ledcAttachPin(IN2, 1);
#endif
  }

 private:
  static void pwm(int pin, uint32_t level) {
#if defined(ESP_ARDUINO_VERSION_MAJOR) && ESP_ARDUINO_VERSION_MAJOR >= 3
    ledcWrite(pin, level);
#else
    ledcWrite(pin == IN1 ? 0 : 1, level);
#endif
  }

  uint8_t data_[7] = {0, 0, 0, 0, 0, 0, 0};
};

BoardHardware board;
rig::Core core(board);

void writeRegister(uint8_t reg, uint8_t value) {
  Wire.beginTransmission(ACCEL_ADDRESS);
  Wire.write(reg);
  Wire.write(value);
  Wire.endTransmission();
}

void setup() {
  pinMode(ENA, OUTPUT);
  pinMode(IN1, OUTPUT);
  pinMode(IN2, OUTPUT);
  digitalWrite(IN1, LOW);
  digitalWrite(IN2, LOW);
  digitalWrite(ENA, HIGH);  // brake until told otherwise
  BoardHardware::setupPwm();
  Serial.setTxBufferSize(1024);  // a few lines' room, so a line rarely waits
  Serial.begin(RIG_BAUD);
  Wire.begin();
  Wire.setClock(400000);  // a sample's read in about 0.2 ms
  writeRegister(0x2A, 0x00);  // MMA8452Q standby
  writeRegister(0x0E, 0x00);  // +/-2 g
  writeRegister(0x2A, 0x01);  // active
  encoder.attachHalfQuad(ENCODER_DT, ENCODER_CLK);
  encoder.setCount(0);
  core.begin(micros());
}

void loop() { core.poll(micros()); }
