#pragma once
// What the parts of the safetensors reader and writer (src/io/safetensors*.cpp) share.
// Internal, not installed.

#include <cstddef>
#include <cstdint>
#include <limits>
#include <map>
#include <string>
#include <vector>

#include "bfa/io/safetensors.hpp"

// Data is read and written as little-endian bytes with memcpy; on a big-endian host every
// element would need a byte swap, which the library does not implement.
static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__,
              "bfa's safetensors reader assumes a little-endian host");

namespace bfa::io::safetensors_internal {

inline constexpr std::uint64_t kInt64Max =
    static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max());

/// True when `s` is well-formed UTF-8 (RFC 3629), as the format requires of every name,
/// metadata key and value.
bool valid_utf8(const std::string& s);

/// The outcome of validating a whole file image.
struct Parsed {
  std::size_t data_offset = 0;  ///< 8 + header length
  std::vector<TensorInfo> tensors;
  std::map<std::string, std::string> metadata;
};

/// Checks a whole file image against every rule of docs/file-formats.md.
/// @param file  names the file in the messages
/// @throws FormatError "<file>: <what is wrong>" at the first rule the bytes break.
Parsed validate(const std::uint8_t* bytes, std::size_t size, const std::string& file,
                const LoadOptions& options);

/// `numel` values as elements of `dtype` (F16, BF16, F32 or F64), little-endian.
std::vector<std::uint8_t> encode(const float* data, std::int64_t numel, Dtype dtype);
std::vector<std::uint8_t> encode(const double* data, std::int64_t numel, Dtype dtype);

}  // namespace bfa::io::safetensors_internal
