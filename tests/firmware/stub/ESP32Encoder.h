// A stub of the ESP32Encoder library: the count is what the test sets.
#pragma once
#include <stdint.h>

class ESP32Encoder {
 public:
  int64_t count = 0;
  int dt = -1, clk = -1;
  void attachHalfQuad(int a, int b) {
    dt = a;
    clk = b;
  }
  void setCount(int64_t c) { count = c; }
  int64_t getCount() { return count; }
};
