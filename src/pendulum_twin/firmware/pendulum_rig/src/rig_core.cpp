// The rig firmware's portable core (see rig_core.h; the protocol: docs/firmware.md).
// pendulum_twin/device/ours.py mirrors this file function for function: change both.
#include "rig_core.h"

namespace rig {

namespace {

// Copy a C string into dst (room for cap bytes with the terminator).
void copyText(char* dst, size_t cap, const char* src) {
  size_t i = 0;
  for (; src[i] && i + 1 < cap; ++i) dst[i] = src[i];
  dst[i] = 0;
}

// A whole number at p: an optional sign (if `sign`), then 1..7 digits.  Advances p.
bool number(const char*& p, bool sign, int32_t& out) {
  bool neg = false;
  if (sign && (*p == '-' || *p == '+')) {
    neg = *p == '-';
    ++p;
  }
  int32_t v = 0;
  int digits = 0;
  while (*p >= '0' && *p <= '9') {
    if (++digits > 7) return false;
    v = v * 10 + (*p - '0');
    ++p;
  }
  if (digits == 0) return false;
  out = neg ? -v : v;
  return true;
}

int32_t absolute(int32_t v) { return v < 0 ? -v : v; }

// Text builder over a fixed buffer (never overflows; lines here are < 120 bytes).
struct Text {
  char* buf;
  size_t cap;
  size_t n;
  Text(char* b, size_t c) : buf(b), cap(c), n(0) { buf[0] = 0; }
  Text& s(const char* t) {
    while (*t && n + 1 < cap) buf[n++] = *t++;
    buf[n] = 0;
    return *this;
  }
  Text& c(char ch) {
    if (n + 1 < cap) buf[n++] = ch;
    buf[n] = 0;
    return *this;
  }
  Text& i(int64_t v) {
    char tmp[24];
    int k = 0;
    uint64_t u = v < 0 ? (uint64_t)(-(v + 1)) + 1 : (uint64_t)v;
    do {
      tmp[k++] = (char)('0' + u % 10);
      u /= 10;
    } while (u);
    if (v < 0) c('-');
    while (k) c(tmp[--k]);
    return *this;
  }
};

}  // namespace

Core::Core(Hardware& hw) : hw_(hw), outLen_(0) { reset(0); }

void Core::begin(uint32_t now) {
  reset(now);
  hw_.bridge(BRAKE, 0);
  version(0, now);
  config("config", 0, now);
}

void Core::reset(uint32_t now) {
  mode_ = BRAKE;
  duty_ = 0;
  lengthUs_ = 0;
  start_ = now;
  seq_ = 0;
  copyText(cmd_, sizeof cmd_, "B");
  periodUs_ = DEFAULT_PERIOD_US;
  watchdogUs_ = (uint32_t)DEFAULT_WATCHDOG_MS * 1000u;
  stopLo_ = DEFAULT_STOP_LO;
  stopHi_ = DEFAULT_STOP_HI;
  dutyLimit_ = DEFAULT_DUTY_LIMIT;
  dutyWindowMs_ = DEFAULT_DUTY_WINDOW_MS;
  nextSample_ = now;
  lastRx_ = now;
  lastPoll_ = now;
  level_ = 0;
  tripped_ = false;
  lines_ = 0;
  dropped_ = 0;
  len_ = 0;
  overflow_ = false;
}

uint32_t Core::untilDue(uint32_t now) const {
  if (mode_ == DRIVE) return 0;
  int32_t d = (int32_t)(nextSample_ - now);
  return d > 0 ? (uint32_t)d : 0;
}

void Core::poll(uint32_t now) {
  // 1. the duty budget over the time since the last pass, at the bridge as it was then:
  // a leaky bucket filled by |duty| and drained by the sustained limit
  uint32_t dt = now - lastPoll_;
  lastPoll_ = now;
  int32_t load = (mode_ == DRIVE ? absolute(duty_) : 0) - dutyLimit_;
  level_ += (int64_t)load * (int64_t)dt;
  if (level_ < 0) level_ = 0;
  // 2. every byte waiting: a whole line is a command, taken at once
  int c;
  while ((c = hw_.readByte()) >= 0) rx(c, now);
  // 3. the drive in force: its end, else the safeties
  if (mode_ == DRIVE) {
    int32_t enc = hw_.encoder();
    char t[64];
    if (now - start_ >= lengthUs_) {
      setIdle(BRAKE, "B", seq_, now);
    } else if (now - lastRx_ >= watchdogUs_) {
      tripped_ = true;
      Text(t, sizeof t).s("watchdog: no byte for ").i(watchdogUs_ / 1000u).s(" ms");
      safetyStop(now, t);
    } else if (towardsStop(duty_, enc)) {
      Text(t, sizeof t).s("end stop: encoder ").i(enc).s(" beyond ").i(duty_ < 0 ? stopHi_ : stopLo_);
      safetyStop(now, t);
    } else if (absolute(duty_) > dutyLimit_ && level_ >= cap()) {
      Text(t, sizeof t).s("duty limit: ").i(dutyLimit_).s(" permille sustained, ").i(dutyWindowMs_)
          .s(" ms at full duty");
      safetyStop(now, t);
    }
  }
  // 4. the sample, on a fixed grid (a late pass takes it late, the grid restarts from it)
  if ((int32_t)(now - nextSample_) >= 0) {
    sample(now);
    nextSample_ += periodUs_;
    if ((int32_t)(now - nextSample_) >= 0) nextSample_ = now + periodUs_;
  }
}

void Core::rx(int c, uint32_t now) {
  lastRx_ = now;  // any byte feeds the watchdog
  if (c == '\n') {
    endLine(now);
  } else if (c == '\r') {
    // ignored: a terminal's line ending
  } else if (len_ < MAX_LINE) {
    line_[len_++] = (char)c;
  } else {
    overflow_ = true;
  }
}

void Core::endLine(uint32_t now) {
  if (len_ == 0 && !overflow_) return;  // an empty line: a keep-alive
  uint32_t seq = ++lines_;
  if (overflow_) {
    char t[48];
    Text(t, sizeof t).s("line longer than ").i((int64_t)MAX_LINE).s(" bytes");
    event("error", seq, now, t);
  } else {
    line_[len_] = 0;
    command(seq, now);
  }
  len_ = 0;
  overflow_ = false;
}

void Core::command(uint32_t seq, uint32_t now) {
  for (size_t k = 0; k < len_; ++k) {
    if (line_[k] < 0x20 || line_[k] > 0x7e) {
      event("error", seq, now, "malformed: not printable ASCII");
      return;
    }
  }
  const char op = line_[0];
  const char* p = line_ + 1;
  int32_t a = 0, b = 0;
  char text[48];
  switch (op) {
    case 'P':
      if (!number(p, true, a) || *p) return event("error", seq, now, "malformed: expected P<ms>");
      if (a == 0 || absolute(a) > MAX_MS) return event("refused", seq, now, "length: 1..1000 ms");
      Text(text, sizeof text).c('P').i(a);
      return startDrive(a < 0 ? -FULL_DUTY : FULL_DUTY, absolute(a), text, seq, now);
    case 'D':
      if (!number(p, true, a) || *p++ != ':' || !number(p, false, b) || *p)
        return event("error", seq, now, "malformed: expected D<permille>:<ms>");
      if (a == 0 || absolute(a) > FULL_DUTY) return event("refused", seq, now, "duty: 1..1000 permille");
      if (b < 1 || b > MAX_MS) return event("refused", seq, now, "length: 1..1000 ms");
      Text(text, sizeof text).c('D').i(a).c(':').i(b);
      return startDrive(a, b, text, seq, now);
    case 'B':
    case 'C':
      if (*p) return event("error", seq, now, op == 'B' ? "malformed: expected B" : "malformed: expected C");
      return setIdle(op == 'B' ? BRAKE : COAST, op == 'B' ? "B" : "C", seq, now);
    case 'R':
      if (*p) return event("error", seq, now, "malformed: expected R");
      tripped_ = false;
      return event("armed", seq, now, "");
    case '?':
      if (*p) return event("error", seq, now, "malformed: expected ?");
      version(seq, now);
      return config("config", seq, now);
    case 'S':
      if (!number(p, false, a) || *p) return event("error", seq, now, "malformed: expected S<hz>");
      if (a < 1 || a > MAX_HZ) return event("refused", seq, now, "rate: 1..200 Hz");
      periodUs_ = 1000000u / (uint32_t)a;
      nextSample_ = now;  // the next sample at once, then on the new grid
      return config("config", seq, now);
    case 'W':
      if (!number(p, false, a) || *p) return event("error", seq, now, "malformed: expected W<ms>");
      if (a < MIN_WATCHDOG_MS || a > MAX_WATCHDOG_MS) return event("refused", seq, now, "watchdog: 10..5000 ms");
      watchdogUs_ = (uint32_t)a * 1000u;
      return config("config", seq, now);
    case 'E':
      if (!number(p, true, a) || *p++ != ':' || !number(p, true, b) || *p)
        return event("error", seq, now, "malformed: expected E<lo>:<hi>");
      if (a >= b || absolute(a) > MAX_STOP || absolute(b) > MAX_STOP)
        return event("refused", seq, now, "end stops: lo < hi, each within +/-100000 counts");
      stopLo_ = a;
      stopHi_ = b;
      return config("config", seq, now);
    case 'U':
      if (!number(p, false, a) || *p++ != ':' || !number(p, false, b) || *p)
        return event("error", seq, now, "malformed: expected U<permille>:<ms>");
      if (a < 1 || a > FULL_DUTY || b < 1 || b > MAX_DUTY_WINDOW_MS)
        return event("refused", seq, now, "duty limit: 1..1000 permille, 1..10000 ms");
      dutyLimit_ = a;
      dutyWindowMs_ = b;
      if (level_ > cap()) level_ = cap();
      return config("config", seq, now);
    default:
      return event("error", seq, now, "unknown command (P D B C R S W E U ?)");
  }
}

void Core::startDrive(int32_t duty, int32_t ms, const char* text, uint32_t seq, uint32_t now) {
  int32_t enc = hw_.encoder();
  if (tripped_) return event("refused", seq, now, "watchdog stop: send R to re-arm");
  if (towardsStop(duty, enc)) return event("refused", seq, now, "end stop: no drive towards it");
  if (absolute(duty) > dutyLimit_ && level_ >= cap()) return event("refused", seq, now, "duty limit: budget spent");
  mode_ = DRIVE;
  duty_ = (int16_t)duty;
  lengthUs_ = (uint32_t)ms * 1000u;
  start_ = now;
  seq_ = seq;
  copyText(cmd_, sizeof cmd_, text);
  hw_.bridge(DRIVE, duty_);
}

void Core::setIdle(Bridge mode, const char* text, uint32_t seq, uint32_t now) {
  mode_ = mode;
  duty_ = 0;
  lengthUs_ = 0;
  start_ = now;
  seq_ = seq;
  copyText(cmd_, sizeof cmd_, text);
  hw_.bridge(mode, 0);
}

void Core::safetyStop(uint32_t now, const char* why) {
  setIdle(BRAKE, "B", seq_, now);  // the stopped command's line: the stop answers it
  event("stop", seq_, now, why);
}

bool Core::towardsStop(int32_t duty, int32_t enc) const {
  // counts grow towards -x: a drive towards -x (duty < 0) meets the stop at stopHi_
  return (duty < 0 && enc >= stopHi_) || (duty > 0 && enc <= stopLo_);
}

int64_t Core::cap() const { return (int64_t)(FULL_DUTY - dutyLimit_) * dutyWindowMs_ * 1000; }

void Core::sample(uint32_t now) {
  int32_t a[3] = {0, 0, 0};
  hw_.accel(a);
  int32_t enc = hw_.encoder();
  Text t(out_, sizeof out_);
  t.i(a[0]).c(',').i(a[1]).c(',').i(a[2]).c(',').i(enc).c(',').i(now).c(',');
  t.s(cmd_).c(',').i(start_).c(',').i(seq_).s("\r\n");
  outLen_ = t.n;
  send();
}

void Core::event(const char* kind, uint32_t seq, uint32_t now, const char* text) {
  Text t(out_, sizeof out_);
  t.c('#').s(kind).c(',').i(seq).c(',').i(now);
  if (*text) t.c(',').s(text);
  t.s("\r\n");
  outLen_ = t.n;
  send();
}

void Core::version(uint32_t seq, uint32_t now) {
  char t[64];
  Text(t, sizeof t).s(NAME).c(',').i(PROTOCOL).s(",dropped=").i(dropped_);
  event("version", seq, now, t);
}

void Core::config(const char* kind, uint32_t seq, uint32_t now) {
  char t[112];
  Text(t, sizeof t)
      .s("period_us=").i(periodUs_)
      .s(",watchdog_ms=").i(watchdogUs_ / 1000u)
      .s(",stop=").i(stopLo_).c(':').i(stopHi_)
      .s(",duty=").i(dutyLimit_).c('/').i(dutyWindowMs_);
  event(kind, seq, now, t);
}

void Core::send() {
  if (!hw_.write(out_, outLen_)) ++dropped_;
}

}  // namespace rig
