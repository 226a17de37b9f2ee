#pragma once
/// @file detail/abi.hpp
/// Eigen's alignment is part of bfa's ABI, so it is fixed rather than left to the caller's
/// flags: Eigen aligns to 16 bytes for SSE2 and to 64 with AVX-512, and a program whose
/// translation units disagree passes matrices across that boundary that one side loads
/// with the wrong alignment. The bfa::bfa target sets both macros PUBLIC (so every
/// translation unit that links it, whatever its -m flags, agrees); a build outside CMake
/// must pass them too.
#include <Eigen/Core>

#if EIGEN_MAX_ALIGN_BYTES != 64 || EIGEN_MAX_STATIC_ALIGN_BYTES != 64
#error \
    "bfa needs -DEIGEN_MAX_ALIGN_BYTES=64 -DEIGEN_MAX_STATIC_ALIGN_BYTES=64 on every translation unit that includes it (the bfa::bfa CMake target adds them): Eigen's alignment would otherwise follow each unit's instruction set and break the ABI between them"
#endif
