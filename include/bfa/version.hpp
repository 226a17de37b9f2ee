#pragma once
/// @file version.hpp
/// Library version, kept in step with CMake's project(VERSION).

#define BFA_VERSION_MAJOR 0
#define BFA_VERSION_MINOR 1
#define BFA_VERSION_PATCH 0
#define BFA_VERSION_STRING "0.1.0"

namespace bfa {
/// The version the compiled library was built as (BFA_VERSION_STRING of its build, which
/// may differ from the headers a caller includes).
const char* version() noexcept;
}  // namespace bfa
