// Unit tests of the rig firmware's core (rig_core.cpp) on a fake board; run from
// tests/test_firmware.py, which compiles this file with the core and fails on a nonzero
// exit.  Each test states the protocol's rule (docs/firmware.md) it holds the core to.
#include <string>
#include <vector>

#include "check.h"
#include "rig_core.h"

using rig::Core;

struct Fake : rig::Hardware {
  std::string rx;
  int32_t count = 0;
  int32_t xyz[3] = {11, -22, 1016};
  rig::Bridge mode = rig::COAST;  // the core must set it at begin()
  int16_t duty = 123;
  std::vector<std::string> lines;
  std::string partial;

  int readByte() override {
    if (rx.empty()) return -1;
    int c = (unsigned char)rx[0];
    rx.erase(0, 1);
    return c;
  }
  int32_t encoder() override { return count; }
  void accel(int32_t a[3]) override {
    for (int k = 0; k < 3; ++k) a[k] = xyz[k];
  }
  void bridge(rig::Bridge m, int16_t d) override {
    mode = m;
    duty = d;
  }
  bool write(const char* text, size_t n) override {
    partial.append(text, n);
    size_t end;
    while ((end = partial.find("\r\n")) != std::string::npos) {
      lines.push_back(partial.substr(0, end));
      partial.erase(0, end + 2);
    }
    return true;
  }
  // the lines since the last call
  std::vector<std::string> take() {
    std::vector<std::string> out;
    out.swap(lines);
    return out;
  }
  int events(const std::string& kind) {
    int n = 0;
    for (auto& l : lines) n += l.rfind("#" + kind + ",", 0) == 0;
    return n;
  }
};

const uint32_t T0 = 346570;

// poll every ms from `from` to `to` (inclusive) [us]
void run(Core& core, uint32_t from, uint32_t to) {
  for (uint32_t t = from;; t += 1000) {
    core.poll(t);
    if (t == to) break;
  }
}

std::vector<std::string> samples(const std::vector<std::string>& lines) {
  std::vector<std::string> out;
  for (auto& l : lines)
    if (!l.empty() && l[0] != '#') out.push_back(l);
  return out;
}

void test_begin_prints_the_version_and_samples_at_once() {
  Fake hw;
  Core core(hw);
  CHECK(hw.lines.empty());  // the constructor touches no hardware (a global on the board)
  core.begin(T0);
  CHECK(hw.mode == rig::BRAKE && hw.duty == 0);
  auto lines = hw.take();
  CHECK_EQ(lines.size(), 2u);
  CHECK_EQ(lines[0], "#version,0,346570,pendulum-rig,1,dropped=0");
  CHECK_EQ(lines[1], "#config,0,346570,period_us=25000,watchdog_ms=250,stop=-300:300,duty=500/1000");
  core.poll(T0);
  lines = hw.take();
  CHECK_EQ(lines.size(), 1u);
  CHECK_EQ(lines[0], "11,-22,1016,0,346570,B,346570,0");  // the stock columns first
}

void test_samples_every_25_ms_during_a_pulse_too() {
  Fake hw;
  Core core(hw);
  core.begin(T0);
  hw.take();
  hw.rx = "P-200\n";
  run(core, T0, T0 + 100000);
  auto s = samples(hw.take());
  CHECK_EQ(s.size(), 5u);  // 0, 25, 50, 75, 100 ms: none is lost to the pulse
  for (auto& l : s) CHECK(contains(l, ",P-200,346570,1"));
  CHECK(hw.mode == rig::DRIVE && hw.duty == -1000);
  CHECK_EQ(core.untilDue(T0 + 100000), 0u);  // driving: every pass matters
}

void test_a_pulse_lasts_exactly_its_length_then_brakes() {
  Fake hw;
  Core core(hw);
  core.begin(T0);
  run(core, T0, T0 + 10000);
  hw.rx = "P150\n";
  uint32_t start = T0 + 11000;
  core.poll(start);
  CHECK(hw.mode == rig::DRIVE && hw.duty == 1000);
  run(core, start + 1000, start + 149000);
  CHECK(hw.mode == rig::DRIVE);
  core.poll(start + 150000);
  CHECK(hw.mode == rig::BRAKE && hw.duty == 0);
  hw.take();
  run(core, start + 151000, start + 200000);
  auto s = samples(hw.take());
  CHECK(!s.empty());
  // after its end the command in force is the brake, started at the pulse's end, set by line 1
  CHECK(contains(s.back(), ",B," + std::to_string(start + 150000) + ",1"));
  CHECK(core.untilDue(start + 200000) > 0);
}

void test_a_new_command_replaces_the_running_one() {
  Fake hw;
  Core core(hw);
  core.begin(T0);
  hw.rx = "P-500\n";
  core.poll(T0);
  run(core, T0 + 1000, T0 + 50000);
  hw.rx = "P100\n";
  core.poll(T0 + 51000);
  CHECK(hw.mode == rig::DRIVE && hw.duty == 1000);
  CHECK_EQ(core.seq(), 2u);
  CHECK_EQ(core.start(), T0 + 51000);
  run(core, T0 + 52000, T0 + 150000);
  CHECK(hw.mode == rig::DRIVE);
  core.poll(T0 + 151000);  // 100 ms after the second, not 500 after the first
  CHECK(hw.mode == rig::BRAKE);
  hw.rx = "D-400:30\n";
  core.poll(T0 + 152000);
  CHECK(hw.mode == rig::DRIVE && hw.duty == -400);
  hw.rx = "C\n";
  core.poll(T0 + 153000);
  CHECK(hw.mode == rig::COAST && hw.duty == 0);
  hw.rx = "B\n";
  core.poll(T0 + 154000);
  CHECK(hw.mode == rig::BRAKE);
}

void test_lengths_and_duties_out_of_range_are_refused() {
  const char* refused[] = {"P0", "P1001", "P-1001", "D0:10", "D500:0", "D1001:5", "D-5:1001", "S0", "S201",
                           "W9", "W5001", "E5:5", "E-100001:0", "U0:10", "U500:0", "U1001:10"};
  for (const char* cmd : refused) {
    Fake hw;
    Core core(hw);
    core.begin(T0);
    hw.take();
    hw.rx = std::string(cmd) + "\n";
    core.poll(T0);
    auto lines = hw.take();
    CHECK(hw.mode == rig::BRAKE);
    CHECK(!lines.empty() && lines[0].rfind("#refused,1,346570,", 0) == 0);
    if (lines.empty() || lines[0].rfind("#refused", 0) != 0) fprintf(stderr, "  not refused: %s\n", cmd);
  }
  const char* accepted[] = {"P1", "P1000", "P-1000", "P+20", "D1000:1", "D-1:1000"};
  for (const char* cmd : accepted) {
    Fake hw;
    Core core(hw);
    core.begin(T0);
    hw.take();
    hw.rx = std::string(cmd) + "\n";
    core.poll(T0);
    CHECK(hw.mode == rig::DRIVE);
    CHECK_EQ(hw.events("refused") + hw.events("error"), 0);
  }
}

void test_malformed_and_oversized_lines_get_one_error_each_and_are_ignored() {
  Fake hw;
  Core core(hw);
  core.begin(T0);
  hw.take();  // the version and config lines
  hw.rx = "P-2x0\nhello\nP\nD100\nB1\n" + std::string(40, '7') + "\n\xff\n";
  core.poll(T0);
  auto lines = hw.take();
  int errors = 0;
  for (auto& l : lines) errors += l.rfind("#error,", 0) == 0;
  CHECK_EQ(errors, 7);
  CHECK(contains(lines[0], "#error,1,346570,malformed: expected P<ms>"));
  CHECK(contains(lines[1], "#error,2,346570,unknown command"));
  CHECK(contains(lines[5], "#error,6,346570,line longer than 32 bytes"));
  CHECK(contains(lines[6], "#error,7,346570,malformed: not printable ASCII"));
  CHECK(hw.mode == rig::BRAKE);
  // empty lines are keep-alives: not numbered; the next command is line 8
  hw.rx = "\n\r\n\nP-50\r\n";
  core.poll(T0 + 1000);
  CHECK(hw.mode == rig::DRIVE);
  CHECK_EQ(core.seq(), 8u);
  // a line cut in two reads is one command
  hw.rx = "P7";
  core.poll(T0 + 2000);
  CHECK_EQ(core.seq(), 8u);
  hw.rx = "0\n";
  core.poll(T0 + 3000);
  CHECK_EQ(core.seq(), 9u);
  CHECK_EQ(core.start(), T0 + 3000);
}

void test_the_watchdog_brakes_a_quiet_drive_and_needs_a_rearm() {
  Fake hw;
  Core core(hw);
  core.begin(T0);
  hw.rx = "P1000\n";
  core.poll(T0);
  run(core, T0 + 1000, T0 + 249000);
  CHECK(hw.mode == rig::DRIVE);
  hw.take();
  core.poll(T0 + 250000);  // 250 ms without a byte
  CHECK(hw.mode == rig::BRAKE);
  auto lines = hw.take();
  CHECK(!lines.empty() && lines[0] == "#stop,1,596570,watchdog: no byte for 250 ms");
  hw.rx = "P100\n";
  core.poll(T0 + 260000);
  CHECK(hw.mode == rig::BRAKE);
  CHECK_EQ(hw.events("refused"), 1);
  CHECK(contains(hw.take()[0], "watchdog stop: send R to re-arm"));
  hw.rx = "B\nR\nP100\n";  // a brake is taken during the stop; R re-arms
  core.poll(T0 + 270000);
  CHECK_EQ(hw.events("armed"), 1);
  CHECK(hw.mode == rig::DRIVE);

  // keep-alives (empty lines) every 200 ms keep a 1000 ms pulse going to its end
  Fake hw2;
  Core core2(hw2);
  core2.begin(T0);
  hw2.rx = "P1000\n";
  for (uint32_t ms = 0; ms < 1000; ++ms) {
    if (ms % 200 == 199) hw2.rx += "\n";
    core2.poll(T0 + ms * 1000);
    if (hw2.mode != rig::DRIVE) break;
  }
  CHECK(hw2.mode == rig::DRIVE);
  CHECK_EQ(hw2.events("stop"), 0);
  core2.poll(T0 + 1000000);
  CHECK(hw2.mode == rig::BRAKE);
  // W sets the watchdog
  Fake hw3;
  Core core3(hw3);
  core3.begin(T0);
  hw3.rx = "W50\nP500\n";
  core3.poll(T0);
  run(core3, T0 + 1000, T0 + 49000);
  CHECK(hw3.mode == rig::DRIVE);
  core3.poll(T0 + 50000);
  CHECK(hw3.mode == rig::BRAKE);
  CHECK_EQ(hw3.events("stop"), 1);
}

void test_the_end_stop_guard_refuses_and_stops_drives_towards_it() {
  Fake hw;
  Core core(hw);
  core.begin(T0);
  hw.count = 300;  // at the -x stop's limit (counts grow towards -x)
  hw.rx = "P-100\n";
  core.poll(T0);
  CHECK(hw.mode == rig::BRAKE);
  CHECK_EQ(hw.events("refused"), 1);
  hw.rx = "P100\n";  // away from it
  core.poll(T0 + 1000);
  CHECK(hw.mode == rig::DRIVE && hw.duty == 1000);
  hw.take();
  // a running drive towards +x stopped where the count reaches the low limit
  hw.count = -299;
  core.poll(T0 + 2000);
  CHECK(hw.mode == rig::DRIVE);
  hw.count = -300;
  core.poll(T0 + 3000);
  CHECK(hw.mode == rig::BRAKE);
  auto lines = hw.take();
  CHECK(!lines.empty() && lines[0] == "#stop,2,349570,end stop: encoder -300 beyond -300");
  // E sets the limits; a drive away from a stop is not latched off
  hw.rx = "E-1000:50\nP-20\n";
  hw.count = 40;
  core.poll(T0 + 4000);
  CHECK(hw.mode == rig::DRIVE && hw.duty == -1000);
  CHECK(contains(hw.take()[0], "#config,3,350570,period_us=25000,watchdog_ms=250,stop=-1000:50,"));
}

void test_the_duty_limit_allows_a_burst_then_the_sustained_mean() {
  Fake hw;
  Core core(hw);
  core.begin(T0);
  uint32_t t = T0;
  hw.rx = "P1000\n";  // from rest: a full burst of the window (1000 ms) runs to its end
  for (int ms = 0; ms <= 1000; ++ms, t += 1000) {
    if (ms % 100 == 50) hw.rx += "\n";  // keep-alives
    core.poll(t);
  }
  CHECK_EQ(hw.events("stop"), 0);
  CHECK(hw.mode == rig::BRAKE);
  hw.rx = "P1000\n";  // the budget is spent: a second burst stops at once
  core.poll(t);
  core.poll(t + 1000);
  CHECK(hw.mode == rig::BRAKE);
  CHECK(hw.events("stop") == 1 && contains(hw.lines.back(), "duty limit: 500 permille sustained, 1000 ms"));
  hw.rx = "D500:100\n";  // at the sustained limit: never stopped
  core.poll(t + 2000);
  run(core, t + 3000, t + 101000);
  CHECK_EQ(hw.events("stop"), 1);
  // a full pulse asked for every 100 ms: over 5 s from rest the drive's mean stays within
  // the limit, (1000 - 500) / 1000 x the window + 0.5 x 5 s = 3000 ms driven at most
  Fake hw2;
  Core core2(hw2);
  core2.begin(T0);
  int driven = 0;
  for (int ms = 0; ms < 5000; ++ms) {
    if (ms % 100 == 0) hw2.rx += "P1000\n";
    core2.poll(T0 + ms * 1000);
    driven += hw2.mode == rig::DRIVE;
  }
  CHECK(driven <= 3000 && driven >= 2900);
  // U sets it; U1000:1 lifts it
  hw2.rx = "U1000:1\nP1000\n";
  core2.poll(T0 + 5001000);
  run(core2, T0 + 5002000, T0 + 5100000);
  CHECK(hw2.mode == rig::DRIVE);
}

void test_the_sample_rate_is_set_by_S() {
  Fake hw;
  Core core(hw);
  core.begin(T0);
  hw.rx = "S200\n";
  run(core, T0, T0 + 100000);
  auto s = samples(hw.take());
  CHECK_EQ(s.size(), 21u);  // at once, then every 5 ms
  hw.rx = "S30\n";
  run(core, T0 + 101000, T0 + 201000);
  auto lines = hw.take();
  CHECK(contains(lines[0], "period_us=33333"));
  CHECK_EQ(samples(lines).size(), 4u);  // at 101 ms, then 134.333 -> 135, 168, 201 (on the grid)
}

void test_micros_wraps_without_a_hitch() {
  Fake hw;
  Core core(hw);
  uint32_t t0 = 0xFFFFFFFFu - 99999u;  // 100 ms before the wrap
  core.begin(t0);
  hw.rx = "P200\n";
  core.poll(t0);
  uint32_t t = t0;
  for (int ms = 1; ms < 200; ++ms) {
    t += 1000;
    core.poll(t);
  }
  CHECK(hw.mode == rig::DRIVE);
  core.poll(t + 1000);
  CHECK(hw.mode == rig::BRAKE);
  CHECK_EQ(samples(hw.take()).size(), 9u);  // 0, 25, ..., 200 ms: the grid goes on over the wrap
}

int main() {
  test_begin_prints_the_version_and_samples_at_once();
  test_samples_every_25_ms_during_a_pulse_too();
  test_a_pulse_lasts_exactly_its_length_then_brakes();
  test_a_new_command_replaces_the_running_one();
  test_lengths_and_duties_out_of_range_are_refused();
  test_malformed_and_oversized_lines_get_one_error_each_and_are_ignored();
  test_the_watchdog_brakes_a_quiet_drive_and_needs_a_rearm();
  test_the_end_stop_guard_refuses_and_stops_drives_towards_it();
  test_the_duty_limit_allows_a_burst_then_the_sustained_mean();
  test_the_sample_rate_is_set_by_S();
  test_micros_wraps_without_a_hitch();
  return report("test_core");
}
