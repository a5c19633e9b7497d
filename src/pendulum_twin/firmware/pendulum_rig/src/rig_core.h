// The rig firmware's portable core: command parser, drive scheduler, sampler, safety.
//
// The same source runs on the rig's ESP32 (pendulum_rig.ino: a thin layer that gives the
// core its Hardware) and on the PC, in the twin's loop (host/rig_sil.cpp, loaded by
// pendulum_twin.device.sil); pendulum_twin/device/ours.py is its Python model, held equal
// to it tick for tick by the tests.  The protocol is docs/firmware.md's.
//
// Nothing here blocks, allocates or reads a clock: Core::poll(now) is one pass of the
// board's loop at time `now` (micros(), wrapping at 2^32); everything else comes through
// the Hardware interface.  Only integer arithmetic, so both builds agree bit for bit.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace rig {

// The H-bridge's states: both inputs low (the motor's terminals shorted), the bridge
// disabled (terminals open), or driving at a signed duty.
enum Bridge : uint8_t { BRAKE = 0, COAST = 1, DRIVE = 2 };

// What the core needs of the board.
class Hardware {
 public:
  virtual ~Hardware() {}
  // The next byte received on the serial port, or -1 when none is waiting.
  virtual int readByte() = 0;
  // The motor encoder's count (grows when the cart moves towards -x, the rig's left).
  virtual int32_t encoder() = 0;
  // The accelerometer's counts x, y, z (a failed read leaves what the buffer held).
  virtual void accel(int32_t xyz[3]) = 0;
  // Set the H-bridge; `duty` in permille, signed (< 0 towards -x), 0 unless DRIVE.
  virtual void bridge(Bridge mode, int16_t duty) = 0;
  // Send `n` bytes (one whole line); false when they could not be sent (a full buffer).
  virtual bool write(const char* text, size_t n) = 0;
};

const char* const NAME = "pendulum-rig";
const int PROTOCOL = 1;

const size_t MAX_LINE = 32;             // bytes of a command line, without its \r\n
const int32_t MAX_MS = 1000;            // a drive's length: 1..MAX_MS ms
const int32_t FULL_DUTY = 1000;         // permille
const int32_t MAX_HZ = 200;             // the sample rate: 1..MAX_HZ Hz
const uint32_t DEFAULT_PERIOD_US = 25000;   // 40 Hz, the course firmwares' rate
const int32_t MIN_WATCHDOG_MS = 10, MAX_WATCHDOG_MS = 5000, DEFAULT_WATCHDOG_MS = 250;
const int32_t MAX_STOP = 100000;        // |end-stop limit| in encoder counts
const int32_t DEFAULT_STOP_LO = -300, DEFAULT_STOP_HI = 300;  // about +/-38 cm from power-on
const int32_t DEFAULT_DUTY_LIMIT = 500;       // permille sustained
const int32_t MAX_DUTY_WINDOW_MS = 10000, DEFAULT_DUTY_WINDOW_MS = 1000;  // ms at full duty from rest

class Core {
 public:
  explicit Core(Hardware& hw);
  // Power-on at `now`: the bridge brakes, the version and config lines are printed,
  // the first sample is due at once.
  void begin(uint32_t now);
  // One pass of the loop at `now` [us]: the duty budget, the bytes received, the drive
  // in force (its end and the safeties), the sample if due.
  void poll(uint32_t now);
  // Microseconds from `now` until poll() has something to do without a new byte:
  // 0 while driving (the safeties watch every pass), else the next sample.
  uint32_t untilDue(uint32_t now) const;
  Bridge mode() const { return mode_; }
  int16_t duty() const { return duty_; }
  // The command in force: when it started [us] and the number of the line that set it.
  uint32_t start() const { return start_; }
  uint32_t seq() const { return seq_; }

 private:
  void rx(int c, uint32_t now);
  void endLine(uint32_t now);
  void command(uint32_t seq, uint32_t now);
  void startDrive(int32_t duty, int32_t ms, const char* text, uint32_t seq, uint32_t now);
  void setIdle(Bridge mode, const char* text, uint32_t seq, uint32_t now);
  void reset(uint32_t now);
  void safetyStop(uint32_t now, const char* why);
  bool towardsStop(int32_t duty, int32_t enc) const;
  int64_t cap() const;
  void sample(uint32_t now);
  void event(const char* kind, uint32_t seq, uint32_t now, const char* text);
  void config(const char* kind, uint32_t seq, uint32_t now);
  void version(uint32_t seq, uint32_t now);
  void send();

  Hardware& hw_;
  // the command in force: what the bridge does, since when, and the line that set it
  Bridge mode_;
  int16_t duty_;
  uint32_t lengthUs_;
  uint32_t start_;
  uint32_t seq_;
  char cmd_[MAX_LINE + 1];
  // settings
  uint32_t periodUs_;
  uint32_t watchdogUs_;
  int32_t stopLo_, stopHi_;
  int32_t dutyLimit_, dutyWindowMs_;
  // state
  uint32_t nextSample_;
  uint32_t lastRx_;
  uint32_t lastPoll_;
  int64_t level_;      // the duty budget used [permille us]
  bool tripped_;       // a watchdog stop, until R
  uint32_t lines_;     // command lines received (empty lines are keep-alives, not counted)
  uint32_t dropped_;   // lines the port could not take
  char line_[MAX_LINE + 1];
  size_t len_;
  bool overflow_;
  char out_[160];
  size_t outLen_;
};

}  // namespace rig
