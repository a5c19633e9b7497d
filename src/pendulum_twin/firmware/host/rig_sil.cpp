// The rig firmware's core on the PC (software in the loop): a C ABI for ctypes.
//
// pendulum_twin.device.sil builds this file with rig_core.cpp into a shared library and
// drives it from the virtual rig, tick by tick on the rig's clock: the bytes that reached
// the board (rig_sil_feed), then one pass of the loop with the rig's encoder count
// (rig_sil_poll), the accelerometer read through a callback at each sample (the twin's
// sensor model), the bridge and the lines printed read back.
#include <stdint.h>
#include <string.h>

#include <string>

#include "rig_core.h"

#if defined(_WIN32)
#define RIG_API extern "C" __declspec(dllexport)
#else
#define RIG_API extern "C" __attribute__((visibility("default")))
#endif

typedef void (*rig_accel_fn)(int32_t* xyz);

namespace {

// The board as the twin gives it: bytes in a queue, the encoder set before each pass,
// the accelerometer a callback, the bridge and the serial output kept for the caller.
class SilHardware : public rig::Hardware {
 public:
  std::string rx;
  size_t rxPos = 0;
  int32_t count = 0;
  rig_accel_fn accelFn = nullptr;
  rig::Bridge mode = rig::BRAKE;
  int16_t duty = 0;
  std::string tx;

  int readByte() override {
    if (rxPos >= rx.size()) {
      rx.clear();
      rxPos = 0;
      return -1;
    }
    return (unsigned char)rx[rxPos++];
  }
  int32_t encoder() override { return count; }
  void accel(int32_t xyz[3]) override {
    if (accelFn) accelFn(xyz);
  }
  void bridge(rig::Bridge m, int16_t d) override {
    mode = m;
    duty = d;
  }
  bool write(const char* text, size_t n) override {
    tx.append(text, n);
    return true;
  }
};

struct Sil {
  SilHardware hw;
  rig::Core core;
  Sil() : core(hw) {}
};

}  // namespace

RIG_API int32_t rig_sil_protocol(void) { return rig::PROTOCOL; }

RIG_API void* rig_sil_new(void) { return new Sil(); }

RIG_API void rig_sil_free(void* h) { delete static_cast<Sil*>(h); }

RIG_API void rig_sil_set_accel(void* h, rig_accel_fn fn) { static_cast<Sil*>(h)->hw.accelFn = fn; }

RIG_API void rig_sil_begin(void* h, uint32_t now) { static_cast<Sil*>(h)->core.begin(now); }

RIG_API void rig_sil_feed(void* h, const uint8_t* data, int32_t n) {
  static_cast<Sil*>(h)->hw.rx.append(reinterpret_cast<const char*>(data), (size_t)n);
}

// The bridge and the command in force into state[0..4]: the bridge's mode, its duty
// [permille], microseconds until the next pass is due (rig::Core::untilDue), the
// command's start [us] and the number of the line that set it.
static void report(Sil* s, uint32_t now, int64_t* state) {
  state[0] = s->hw.mode;
  state[1] = s->hw.duty;
  state[2] = s->core.untilDue(now);
  state[3] = s->core.start();
  state[4] = s->core.seq();
}

// One pass at `now` with the encoder at `encoder`, then the state (report); returns the
// bytes of output waiting (rig_sil_take).
RIG_API int32_t rig_sil_poll(void* h, uint32_t now, int32_t encoder, int64_t* state) {
  Sil* s = static_cast<Sil*>(h);
  s->hw.count = encoder;
  s->core.poll(now);
  report(s, now, state);
  return (int32_t)s->hw.tx.size();
}

// The state without a pass (after rig_sil_begin), as rig_sil_poll's.
RIG_API int32_t rig_sil_state(void* h, uint32_t now, int64_t* state) {
  Sil* s = static_cast<Sil*>(h);
  report(s, now, state);
  return (int32_t)s->hw.tx.size();
}

// Move up to `cap` bytes of the output into buf; returns how many.
RIG_API int32_t rig_sil_take(void* h, char* buf, int32_t cap) {
  std::string& tx = static_cast<Sil*>(h)->hw.tx;
  size_t n = tx.size() < (size_t)cap ? tx.size() : (size_t)cap;
  memcpy(buf, tx.data(), n);
  tx.erase(0, n);
  return (int32_t)n;
}
