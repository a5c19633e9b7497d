// A minimal test harness for the firmware's C++ tests (run from tests/test_firmware.py):
// CHECK(cond) reports a failure with its line and goes on; main returns the count.
#pragma once
#include <stdio.h>

#include <string>

static int failures = 0;
static int checks = 0;

#define CHECK(cond)                                                   \
  do {                                                                \
    ++checks;                                                         \
    if (!(cond)) {                                                    \
      ++failures;                                                     \
      fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
    }                                                                 \
  } while (0)

#define CHECK_EQ(a, b)                                                                  \
  do {                                                                                  \
    ++checks;                                                                           \
    if (!((a) == (b))) {                                                                \
      ++failures;                                                                       \
      fprintf(stderr, "%s:%d: CHECK_EQ failed: %s == %s\n", __FILE__, __LINE__, #a, #b); \
    }                                                                                   \
  } while (0)

static inline bool contains(const std::string& s, const std::string& part) {
  return s.find(part) != std::string::npos;
}

static inline int report(const char* name) {
#ifdef RIG_TEST_SELFCHECK
  CHECK(!"the harness reports a failing check");  // tests/test_firmware.py: a failure fails
#endif
  printf("%s: %d checks, %d failed\n", name, checks, failures);
  return failures ? 1 : 0;
}
