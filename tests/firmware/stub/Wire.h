// A stub of the Arduino Wire (I2C) library: reads give the bytes the test put in `reply`.
#pragma once
#include <stdint.h>

#include <string>

class TwoWire {
 public:
  std::string reply;   // what the next requestFrom returns (the MMA8452Q's registers)
  bool fail = false;   // a failed read: nothing comes
  size_t pos = 0;
  void begin() {}
  void setClock(uint32_t) {}
  void beginTransmission(int) {}
  size_t write(uint8_t) { return 1; }
  uint8_t endTransmission(bool = true) { return fail ? 2 : 0; }
  uint8_t requestFrom(int, int n) {
    pos = 0;
    return fail ? 0 : (uint8_t)(n < (int)reply.size() ? n : reply.size());
  }
  int read() { return pos < reply.size() ? (unsigned char)reply[pos++] : -1; }
};
inline TwoWire Wire;
