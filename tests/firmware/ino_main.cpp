// The Arduino sketch (pendulum_rig.ino) built on the PC against a stub of the Arduino
// headers (tests/firmware/stub) and run: setup(), then loop() with the clock moved on.
// Compiled once per ESP32 core API (-DESP_ARDUINO_VERSION_MAJOR=2 or 3) by
// tests/test_firmware.py, so a syntax error cannot reach a student's board; the run
// checks the thin layer's wiring: the pins, the PWM, the accelerometer's bytes.
#include "pendulum_rig.ino"

#include "check.h"

static void step_ms(int n) {
  for (int k = 0; k < n; ++k) {
    stub::now_us += 1000;
    loop();
  }
}

int main() {
  stub::now_us = 346570;
  // the MMA8452Q's status and x, y, z: 12-bit counts left-justified, two's complement
  int x = -5, y = 40, z = 1016;
  auto put = [](int v) { return std::string{(char)(((v & 0xFFF) << 4) >> 8), (char)(((v & 0xFFF) << 4) & 0xFF)}; };
  Wire.reply = std::string(1, '\0') + put(x) + put(y) + put(z);
  setup();
  CHECK_EQ(stub::pwm_bits, 10);
  CHECK(::encoder.dt == 19 && ::encoder.clk == 18);  // attachHalfQuad(DT, CLK), as the course's
  CHECK(stub::pins[15] == HIGH && stub::pwm[2] == 0 && stub::pwm[4] == 0);  // braking
  loop();
  CHECK(contains(Serial.out, "#version,0,346570,pendulum-rig,1,dropped=0\r\n"));
  CHECK(contains(Serial.out, "-5,40,1016,0,346570,B,346570,0\r\n"));
  // a pulse towards -x (the rig's left): IN1 at full PWM, IN2 low, ENA high
  ::encoder.count = 12;
  Serial.in = "P-100\n";
  step_ms(1);
  CHECK(stub::pwm[2] == 1024 && stub::pwm[4] == 0 && stub::pins[15] == HIGH);
  Serial.out.clear();
  step_ms(50);
  CHECK(contains(Serial.out, ",12,"));                   // samples during the pulse ...
  CHECK(contains(Serial.out, ",P-100,347570,1\r\n"));    // ... with the command in force
  step_ms(50);
  CHECK(stub::pwm[2] == 0 && stub::pwm[4] == 0);         // ended: brake
  // a PWM drive towards +x: IN2 at 30 %, IN1 low
  Serial.in = "D300:20\n";
  step_ms(1);
  CHECK(stub::pwm[4] == 307 && stub::pwm[2] == 0);
  // coast: ENA low
  Serial.in = "C\n";
  step_ms(1);
  CHECK(stub::pins[15] == LOW && stub::pwm[2] == 0 && stub::pwm[4] == 0);
  // a failed I2C read keeps the last values (as the course firmware prints its buffer)
  Wire.fail = true;
  Serial.out.clear();
  step_ms(30);
  CHECK(contains(Serial.out, "-5,40,1016,12,"));
  // a full transmit buffer drops the line without blocking, and the version line counts it
  Serial.room = 10;
  step_ms(30);
  Serial.room = 1 << 20;
  Serial.in = "?\n";
  step_ms(1);
  CHECK(contains(Serial.out, "pendulum-rig,1,dropped=1\r\n") || contains(Serial.out, "pendulum-rig,1,dropped=2\r\n"));
  return report("ino_main");
}
