// A stub of the Arduino core for the ESP32, enough to compile and run pendulum_rig.ino
// on the PC (tests/test_firmware.py): the pins, the LEDC PWM of both core versions, a
// clock the test sets and a serial port with scripted input and recorded output.
#pragma once
#include <stddef.h>
#include <stdint.h>

#include <map>
#include <string>

#define HIGH 1
#define LOW 0
#define OUTPUT 1
#define INPUT 0

namespace stub {
inline uint32_t now_us = 0;
inline std::map<int, int> pins;      // digitalWrite
inline std::map<int, uint32_t> pwm;  // ledcWrite, by pin
inline std::map<int, int> channel_pin;
inline int pwm_bits = 0;
}  // namespace stub

inline uint32_t micros() { return stub::now_us; }
inline unsigned long millis() { return stub::now_us / 1000; }
inline void delay(uint32_t ms) { stub::now_us += ms * 1000; }
inline void pinMode(int, int) {}
inline void digitalWrite(int pin, int v) { stub::pins[pin] = v; }

#if defined(ESP_ARDUINO_VERSION_MAJOR) && ESP_ARDUINO_VERSION_MAJOR >= 3
inline bool ledcAttach(int pin, uint32_t, uint8_t bits) {
  stub::pwm[pin] = 0;
  stub::pwm_bits = bits;
  return true;
}
inline bool ledcWrite(int pin, uint32_t duty) {
  stub::pwm[pin] = duty;
  return true;
}
#else
inline uint32_t ledcSetup(uint8_t, uint32_t freq, uint8_t bits) {
  stub::pwm_bits = bits;
  return freq;
}
inline void ledcAttachPin(uint8_t pin, uint8_t ch) { stub::channel_pin[ch] = pin; }
inline void ledcWrite(uint8_t ch, uint32_t duty) { stub::pwm[stub::channel_pin[ch]] = duty; }
#endif

class StubSerial {
 public:
  std::string in, out;
  size_t room = 1 << 20;  // availableForWrite()
  void begin(unsigned long) {}
  size_t setTxBufferSize(size_t n) { return n; }
  int available() { return (int)in.size(); }
  int read() {
    if (in.empty()) return -1;
    int c = (unsigned char)in[0];
    in.erase(0, 1);
    return c;
  }
  int availableForWrite() { return (int)room; }
  size_t write(const uint8_t* data, size_t n) {
    out.append((const char*)data, n);
    return n;
  }
};
inline StubSerial Serial;
