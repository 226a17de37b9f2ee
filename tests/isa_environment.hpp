#pragma once
// ctest runs some executables once per forced kernel set (BFA_ISA=baseline, avx2; see
// tests/CMakeLists.txt) on every machine: a set this machine lacks skips the whole run
// instead of failing at the first configuration.
#include <gtest/gtest.h>

#include <cstdlib>
#include <cstring>

#include "bfa/detail/dispatch.hpp"

namespace bfa::testing {

class IsaEnvironment : public ::testing::Environment {
 public:
  void SetUp() override {
    const char* env = std::getenv("BFA_ISA");
    if (env == nullptr) return;
    for (Isa isa : {Isa::baseline, Isa::avx2, Isa::avx512})
      if (std::strcmp(env, to_string(isa)) == 0 && !isa_supported(isa))
        GTEST_SKIP() << "BFA_ISA=" << env << ": this CPU runs at most "
                     << to_string(detected_isa());
  }
};

inline ::testing::Environment* const kIsaEnvironment =
    ::testing::AddGlobalTestEnvironment(new IsaEnvironment);

}  // namespace bfa::testing
