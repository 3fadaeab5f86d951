// libFuzzer target over the generated controller's API (see fuzz_driver.hpp):
//   cmake -DNMPC_FUZZ=ON -DCMAKE_CXX_COMPILER=clang++ ... ; ./nmpc_fuzz -max_total_time=60
// At exit it prints the calls made over the whole session (the figure the fuzz report needs).
#include <cstdio>
#include <cstdlib>

#include "fuzz_driver.hpp"

static fuzz::Stats session;

static void report() {
    std::fprintf(stderr, "nmpc_fuzz: %ld calls, %ld updates, %ld inits, %ld violations\n",
                 session.calls, session.updates, session.inits, session.violations);
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    static adapter::Controller ctl;
    static const int registered = std::atexit(report);
    (void)registered;
    fuzz::BytesSource src{data, size};
    if (fuzz::run(ctl, src, 1 << 20, session)) std::abort();  // a finding
    return 0;
}
