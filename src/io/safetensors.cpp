/// @file io/safetensors.cpp
/// The safetensors reader's validation (docs/file-formats.md), the element conversions and the
/// writer.
///
/// The header is parsed with nlohmann-json's SAX interface rather than into a DOM: the
/// DOM parser keeps the last of two equal keys silently, while a SAX handler sees every
/// key and can refuse duplicates; it also stops at the first event that does not fit the
/// schema, so a hostile header (deep nesting, huge arrays of the wrong type) costs no
/// more than reading it once.

#include "bfa/io/safetensors.hpp"

#include "bfa/io/file.hpp"

#include <Eigen/Core>
#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <nlohmann/json.hpp>
#include <numeric>
#include <optional>
#include <set>
#include <stdexcept>
#include <system_error>
#include <utility>

// Data is read and written as little-endian bytes with memcpy; on a big-endian host every
// element would need a byte swap, which the library does not implement.
static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__,
              "bfa's safetensors reader assumes a little-endian host");

#include "messages.hpp"

namespace bfa::io {
namespace {

using messages::shape_text;
using messages::shown;

constexpr std::uint64_t kInt64Max =
    static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max());

/// Throws FormatError("<file>: <message>").
template <class... Args>
[[noreturn]] void refuse(const std::string& file, Args&&... args) {
  bfa::detail::fail<FormatError>(bfa::detail::concat(file, ": ", std::forward<Args>(args)...));
}

std::optional<Dtype> readable_dtype(std::string_view s) {
  if (s == "F16") return Dtype::F16;
  if (s == "BF16") return Dtype::BF16;
  if (s == "F32") return Dtype::F32;
  if (s == "F64") return Dtype::F64;
  if (s == "I64") return Dtype::I64;
  return std::nullopt;
}

/// The other dtype names of the format, so that a file using one is refused as
/// "not supported" rather than as garbage.
bool is_standard_dtype(std::string_view s) {
  static constexpr const char* kNames[] = {"BOOL",    "U8",      "I8",      "I16",     "U16",
                                           "I32",     "U32",     "U64",     "F8_E4M3", "F8_E5M2",
                                           "F8_E8M0", "F6_E2M3", "F6_E3M2", "F4",      "C64"};
  return std::any_of(std::begin(kNames), std::end(kNames), [s](const char* n) { return s == n; });
}

/// Offset of the first byte that does not belong to well-formed UTF-8 (RFC 3629: no
/// overlong forms, no surrogates, nothing above U+10FFFF), or npos.
std::size_t find_invalid_utf8(const std::uint8_t* p, std::size_t n) {
  std::size_t i = 0;
  while (i < n) {
    const std::uint8_t c = p[i];
    if (c < 0x80) {
      ++i;
      continue;
    }
    std::size_t len = 0;
    std::uint32_t cp = 0;
    std::uint32_t min = 0;
    if ((c & 0xE0) == 0xC0) {
      len = 2, cp = c & 0x1F, min = 0x80;
    } else if ((c & 0xF0) == 0xE0) {
      len = 3, cp = c & 0x0F, min = 0x800;
    } else if ((c & 0xF8) == 0xF0) {
      len = 4, cp = c & 0x07, min = 0x10000;
    } else {
      return i;
    }
    if (n - i < len) return i;
    for (std::size_t k = 1; k < len; ++k) {
      if ((p[i + k] & 0xC0) != 0x80) return i;
      cp = (cp << 6) | (p[i + k] & 0x3F);
    }
    if (cp < min || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return i;
    i += len;
  }
  return std::string::npos;
}

bool valid_utf8(const std::string& s) {
  return find_invalid_utf8(reinterpret_cast<const std::uint8_t*>(s.data()), s.size()) ==
         std::string::npos;
}

std::string hex_byte(std::uint8_t b) {
  static constexpr char kDigits[] = "0123456789abcdef";
  return std::string("0x") + kDigits[b >> 4] + kDigits[b & 15];
}

/// One header entry as written, before its values are checked.
struct RawTensor {
  std::string name;
  std::string dtype;
  std::vector<std::uint64_t> shape;
  std::vector<std::uint64_t> offsets;
  bool has_dtype = false;
  bool has_shape = false;
  bool has_offsets = false;
};

/// SAX handler that accepts exactly the safetensors header schema:
///   { "__metadata__": { string: string, ... }?,
///     name: { "dtype": string, "shape": [uint, ...], "data_offsets": [uint, uint] }, ... }
/// Any other event records a message and stops the parse.
class HeaderSax final : public nlohmann::json_sax<nlohmann::json> {
 public:
  std::vector<RawTensor> tensors;
  std::map<std::string, std::string> metadata;
  std::string error;  ///< why the parse stopped; empty when it did not

  /// True once the root object has been closed (a parse error after it is trailing data).
  bool done() const noexcept { return state_ == State::kDone; }

  bool null() override { return value("null"); }
  bool boolean(bool) override { return value("a boolean"); }
  bool number_integer(number_integer_t v) override {
    // nlohmann reports every literal with a leading '-' here (and only those).
    if (state_ == State::kArray) {
      return stop(array_context(), " entry ", v == 0 ? std::string("-0") : std::to_string(v),
                  " is a negative integer");
    }
    return value("a number");
  }
  bool number_unsigned(number_unsigned_t v) override {
    if (state_ == State::kArray) {
      array_->push_back(v);
      return true;
    }
    return value("a number");
  }
  bool number_float(number_float_t, const string_t& text) override {
    if (state_ == State::kArray) {
      // nlohmann falls back to a double for an integer literal too large for 64 bits; the
      // literal text tells it apart from a fraction or exponent.
      if (text.find_first_of(".eE") == std::string::npos) {
        return stop(array_context(), " entry ", shown(text), " does not fit in 64 bits");
      }
      return stop(array_context(), " entry ", shown(text),
                  " is not an integer literal (fractions, exponents and forms like 1.0 are "
                  "refused)");
    }
    return value("a number");
  }
  bool string(string_t& s) override {
    switch (state_) {
      case State::kMetaValue:
        metadata.emplace(key_, s);
        state_ = State::kMetaKey;
        return true;
      case State::kTensorValue:
        if (field_ == Field::kDtype) {
          tensors.back().dtype = s;
          state_ = State::kTensorKey;
          return true;
        }
        return value("a string");
      default:
        return value("a string");
    }
  }
  bool binary(binary_t&) override { return value("binary data"); }

  bool start_object(std::size_t) override {
    switch (state_) {
      case State::kStart:
        state_ = State::kRootKey;
        return true;
      case State::kRootValue:
        if (key_ == "__metadata__") {
          state_ = State::kMetaKey;
        } else {
          tensors.push_back(RawTensor{});
          tensors.back().name = key_;
          state_ = State::kTensorKey;
        }
        return true;
      default:
        return value("an object");
    }
  }

  bool key(string_t& k) override {
    switch (state_) {
      case State::kRootKey:
        if (!root_keys_.insert(k).second) {
          return k == "__metadata__" ? stop("duplicate key '__metadata__'")
                                     : stop("duplicate tensor name '", shown(k), "'");
        }
        key_ = k;
        state_ = State::kRootValue;
        return true;
      case State::kMetaKey:
        if (metadata.count(k)) return stop("__metadata__ has a duplicate key '", shown(k), "'");
        key_ = k;
        state_ = State::kMetaValue;
        return true;
      case State::kTensorKey: {
        RawTensor& t = tensors.back();
        bool* seen = nullptr;
        if (k == "dtype") {
          field_ = Field::kDtype, seen = &t.has_dtype;
        } else if (k == "shape") {
          field_ = Field::kShape, seen = &t.has_shape;
        } else if (k == "data_offsets") {
          field_ = Field::kOffsets, seen = &t.has_offsets;
        } else {
          return stop("tensor '", shown(t.name), "' has an unknown field '", shown(k),
                      "' (allowed: dtype, shape, data_offsets)");
        }
        if (*seen)
          return stop("tensor '", shown(t.name), "' has a duplicate field '", shown(k), "'");
        *seen = true;
        state_ = State::kTensorValue;
        return true;
      }
      default:
        // nlohmann only reports keys inside objects, and every object state is above.
        return stop("unexpected key '", shown(k), "'");
    }
  }

  bool end_object() override {
    switch (state_) {
      case State::kRootKey:
        state_ = State::kDone;
        return true;
      case State::kMetaKey:
        state_ = State::kRootKey;
        return true;
      case State::kTensorKey: {
        const RawTensor& t = tensors.back();
        if (!t.has_dtype) return stop("tensor '", shown(t.name), "' is missing 'dtype'");
        if (!t.has_shape) return stop("tensor '", shown(t.name), "' is missing 'shape'");
        if (!t.has_offsets) return stop("tensor '", shown(t.name), "' is missing 'data_offsets'");
        state_ = State::kRootKey;
        return true;
      }
      default:
        return stop("unexpected end of object");
    }
  }

  bool start_array(std::size_t) override {
    if (state_ == State::kTensorValue && field_ != Field::kDtype) {
      array_ = field_ == Field::kShape ? &tensors.back().shape : &tensors.back().offsets;
      state_ = State::kArray;
      return true;
    }
    return value("an array");
  }

  bool end_array() override {
    if (state_ != State::kArray) return stop("unexpected end of array");
    if (field_ == Field::kOffsets && array_->size() != 2) {
      return stop("tensor '", shown(tensors.back().name),
                  "': data_offsets must have exactly two entries [begin, end], found ",
                  array_->size());
    }
    array_ = nullptr;
    state_ = State::kTensorKey;
    return true;
  }

  bool parse_error(std::size_t position, const std::string&,
                   const nlohmann::detail::exception& ex) override {
    if (state_ == State::kDone) {
      return stop("header has data after the JSON object (at header byte ", position - 1,
                  "); only spaces may follow it");
    }
    return stop("header is not valid JSON: ", shown(ex.what(), 400));
  }

 private:
  enum class State {
    kStart,        // before the root value
    kRootKey,      // in the root object, before a key or its end
    kRootValue,    // after a root key: a tensor object or the metadata object
    kMetaKey,      // in __metadata__, before a key or its end
    kMetaValue,    // after a metadata key: a string
    kTensorKey,    // in a tensor object, before a field or its end
    kTensorValue,  // after a field name
    kArray,        // in shape or data_offsets
    kDone,         // root object closed
  };
  enum class Field { kDtype, kShape, kOffsets };

  template <class... Args>
  bool stop(Args&&... args) {
    if (error.empty()) error = bfa::detail::concat(std::forward<Args>(args)...);
    return false;
  }

  std::string array_context() const {
    return bfa::detail::concat("tensor '", shown(tensors.back().name),
                               "': ", field_ == Field::kShape ? "shape" : "data_offsets");
  }

  /// A value event that the current position does not allow; `kind` names what came.
  bool value(const char* kind) {
    switch (state_) {
      case State::kStart:
        return stop("header is not a JSON object (its root is ", kind, ")");
      case State::kRootValue:
        if (key_ == "__metadata__") {
          return stop("__metadata__ must be an object of strings, found ", kind);
        }
        return stop("tensor '", shown(key_), "' must be a JSON object, found ", kind);
      case State::kMetaValue:
        return stop("__metadata__ value for '", shown(key_), "' must be a string, found ", kind);
      case State::kTensorValue:
        if (field_ == Field::kDtype) {
          return stop("tensor '", shown(tensors.back().name), "': dtype must be a string, found ",
                      kind);
        }
        return stop("tensor '", shown(tensors.back().name),
                    "': ", field_ == Field::kShape ? "shape" : "data_offsets",
                    " must be an array of unsigned integers, found ", kind);
      case State::kArray:
        return stop(array_context(), " entries must be unsigned integers, found ", kind);
      default:
        return stop("unexpected ", kind, " in the header");
    }
  }

  State state_ = State::kStart;
  Field field_ = Field::kDtype;
  std::string key_;
  std::set<std::string> root_keys_;
  std::vector<std::uint64_t>* array_ = nullptr;
};

/// The outcome of validating a whole file image.
struct Parsed {
  std::size_t data_offset = 0;  ///< 8 + header length
  std::vector<TensorInfo> tensors;
  std::map<std::string, std::string> metadata;
};

/// Parses the header text, enforcing the JSON-level rules.
HeaderSax parse_header(const std::uint8_t* h, std::size_t n, const std::string& file) {
  if (n == 0) refuse(file, "header is empty (length 0); it must hold a JSON object");
  const std::size_t bad = find_invalid_utf8(h, n);
  if (bad != std::string::npos) {
    refuse(file, "header is not valid UTF-8 (byte ", hex_byte(h[bad]), " at header byte ", bad,
           ")");
  }
  // nlohmann's lexer takes a raw NUL for the end of the input, so `{...}\0 garbage }`
  // would parse as `{...}`; JSON allows no raw NUL anywhere, so refuse it first.
  if (const void* nul = std::memchr(h, 0, n)) {
    refuse(file, "header has a NUL byte at header byte ", static_cast<const std::uint8_t*>(nul) - h,
           " (JSON allows none)");
  }
  // nlohmann would also skip leading whitespace and a byte-order mark; the reference
  // reader requires the header to start with the object.
  if (h[0] == ' ' || h[0] == '\t' || h[0] == '\n' || h[0] == '\r' || h[0] == 0xEF) {
    refuse(file, "header starts with byte ", hex_byte(h[0]), "; it must start with '{'");
  }
  // The reference writer pads with spaces; nothing else may follow the object.
  std::size_t len = n;
  while (len > 0 && h[len - 1] == ' ') --len;

  HeaderSax sax;
  const char* first = reinterpret_cast<const char*>(h);
  bool ok = false;
  try {
    ok = nlohmann::json::sax_parse(first, first + len, &sax, nlohmann::json::input_format_t::json,
                                   /*strict=*/true, /*ignore_comments=*/false);
  } catch (const nlohmann::json::exception& e) {
    refuse(file, "header is not valid JSON: ", shown(e.what(), 400));
  }
  if (!ok) refuse(file, sax.error.empty() ? std::string("header is not valid JSON") : sax.error);
  if (h[len - 1] != '}') {
    // The strict parse skipped JSON whitespace other than spaces after the object.
    refuse(file, "header has data after the JSON object (byte ", hex_byte(h[len - 1]),
           "); only spaces may follow it");
  }
  return sax;
}

Parsed validate(const std::uint8_t* bytes, std::size_t size, const std::string& file,
                const LoadOptions& options) {
  if (size < 8) {
    refuse(file, "file has ", size,
           " bytes, fewer than the 8 of the header length; not a safetensors file");
  }
  std::uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | bytes[i];
  // A length beyond the cap or the file, with no JSON object after it: the file
  // is something else (text, an image, random bytes), and saying so helps more than the
  // length its first 8 bytes happen to spell. A '{' at byte 8 is a safetensors header whose
  // length is wrong or too large, and gets the precise message below.
  const bool length_fits = n <= options.max_header_bytes && n <= size - 8;
  if (!length_fits && (size == 8 || bytes[8] != '{')) {
    refuse(file, "not a safetensors file: its first 8 bytes, read as the header length, give ", n,
           n > size - 8 ? bfa::detail::concat(", more than the file's ", size, " bytes")
                        : bfa::detail::concat(", above the cap of ", options.max_header_bytes),
           ", and no JSON header ('{') follows them");
  }
  if (n > options.max_header_bytes) {
    refuse(file, "header length ", n, " exceeds the cap of ", options.max_header_bytes,
           " bytes (LoadOptions::max_header_bytes)");
  }
  if (n > size - 8) refuse(file, "header length ", n, " exceeds the file (", size, " bytes)");

  Parsed out;
  out.data_offset = 8 + static_cast<std::size_t>(n);
  const std::size_t data_size = size - out.data_offset;
  HeaderSax sax = parse_header(bytes + 8, static_cast<std::size_t>(n), file);
  out.metadata = std::move(sax.metadata);

  out.tensors.reserve(sax.tensors.size());
  for (RawTensor& raw : sax.tensors) {
    const std::string& name = raw.name;
    const std::optional<Dtype> dtype = readable_dtype(raw.dtype);
    if (!dtype) {
      if (is_standard_dtype(raw.dtype)) {
        refuse(file, "tensor '", shown(name), "': dtype ", shown(raw.dtype),
               " is not supported (F16, BF16, F32, F64, I64 are)");
      }
      refuse(file, "tensor '", shown(name), "': unknown dtype '", shown(raw.dtype), "'");
    }

    // Every reshape of the tensor (matrix() folds trailing axes) must have representable
    // extents, so the product is taken over the non-zero extents even when one is 0.
    std::uint64_t product = 1;
    bool has_zero = false;
    for (const std::uint64_t d : raw.shape) {
      if (d > kInt64Max) {
        refuse(file, "tensor '", shown(name), "': shape entry ", d, " exceeds 2^63 - 1");
      }
      if (d == 0) {
        has_zero = true;
      } else if (product > kInt64Max / d) {
        refuse(file, "tensor '", shown(name), "': element count of shape ", shape_text(raw.shape),
               " overflows 64 bits");
      } else {
        product *= d;
      }
    }
    const std::uint64_t numel = has_zero ? 0 : product;
    const std::uint64_t esize = dtype_size(*dtype);
    if (numel > std::numeric_limits<std::uint64_t>::max() / esize ||
        numel * esize > std::numeric_limits<std::size_t>::max()) {
      refuse(file, "tensor '", shown(name), "': byte size of shape ", shape_text(raw.shape), " x ",
             shown(raw.dtype), " overflows 64 bits");
    }
    const std::uint64_t nbytes = numel * esize;

    const std::uint64_t begin = raw.offsets[0];
    const std::uint64_t end = raw.offsets[1];
    if (begin > end) {
      refuse(file, "tensor '", shown(name), "': data_offsets [", begin, ", ", end,
             "] are reversed (begin > end)");
    }
    if (end > data_size) {
      refuse(file, "tensor '", shown(name), "': data_offsets [", begin, ", ", end,
             "] run past the end of the data section (", data_size, " bytes)");
    }
    if (end - begin != nbytes) {
      refuse(file, "tensor '", shown(name), "' has ", end - begin, " bytes but shape ",
             shape_text(raw.shape), " x ", shown(raw.dtype), " needs ", nbytes);
    }

    TensorInfo info;
    info.name = std::move(raw.name);
    info.dtype = *dtype;
    info.shape.assign(raw.shape.begin(), raw.shape.end());
    info.begin = static_cast<std::size_t>(begin);
    info.end = static_cast<std::size_t>(end);
    out.tensors.push_back(std::move(info));
  }

  // Tiling: sorted by offset, each tensor starts where the previous one ended.
  std::stable_sort(out.tensors.begin(), out.tensors.end(),
                   [](const TensorInfo& a, const TensorInfo& b) {
                     return a.begin != b.begin ? a.begin < b.begin : a.end < b.end;
                   });
  std::size_t cursor = 0;
  const TensorInfo* previous = nullptr;  // the tensor that ends at `cursor`
  for (const TensorInfo& t : out.tensors) {
    if (t.begin > cursor) {
      if (previous == nullptr) {
        refuse(file, "tensor '", shown(t.name),
               "' is the first in the data section but starts at byte ", t.begin,
               "; the data must start at 0");
      }
      refuse(file, "hole in the data section: bytes [", cursor, ", ", t.begin,
             ") lie between tensor '", shown(previous->name), "' and tensor '", shown(t.name),
             "' and belong to no tensor");
    }
    if (t.begin < cursor) {
      refuse(file, "tensor '", shown(t.name), "' (bytes [", t.begin, ", ", t.end,
             ")) overlaps tensor '", shown(previous->name), "' (bytes [", previous->begin, ", ",
             previous->end, "))");
    }
    cursor = t.end;
    previous = &t;
  }
  if (cursor != data_size) {
    refuse(file, "the tensors end at byte ", cursor, " but the data section has ", data_size,
           " bytes (", data_size - cursor, " trailing bytes)");
  }
  return out;
}

template <class T>
T load_le(const std::uint8_t* p) noexcept {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}

/// Element `p` of dtype `dtype`, converted to Scalar.
template <class Scalar>
Scalar load_element(const std::uint8_t* p, Dtype dtype) noexcept {
  switch (dtype) {
    case Dtype::F16:
      return static_cast<Scalar>(
          static_cast<float>(Eigen::numext::bit_cast<Eigen::half>(load_le<std::uint16_t>(p))));
    case Dtype::BF16:
      return static_cast<Scalar>(
          static_cast<float>(Eigen::numext::bit_cast<Eigen::bfloat16>(load_le<std::uint16_t>(p))));
    case Dtype::F32:
      return static_cast<Scalar>(load_le<float>(p));
    case Dtype::F64:
      return static_cast<Scalar>(load_le<double>(p));
    case Dtype::I64:
      return static_cast<Scalar>(load_le<std::int64_t>(p));
  }
  return Scalar(0);
}

template <class Scalar>
void convert_all(const std::uint8_t* src, Dtype dtype, std::int64_t numel, Scalar* out) {
  const std::size_t n = static_cast<std::size_t>(numel);
  if (n == 0) return;
  // Same representation: one bulk copy (memcpy has no alignment requirement).
  if ((std::is_same_v<Scalar, float> && dtype == Dtype::F32) ||
      (std::is_same_v<Scalar, double> && dtype == Dtype::F64)) {
    std::memcpy(out, src, n * sizeof(Scalar));
    return;
  }
  const std::size_t step = dtype_size(dtype);
  // One switch per tensor, not per element.
  switch (dtype) {
    case Dtype::F16:
      for (std::size_t i = 0; i < n; ++i) out[i] = load_element<Scalar>(src + i * step, Dtype::F16);
      break;
    case Dtype::BF16:
      for (std::size_t i = 0; i < n; ++i)
        out[i] = load_element<Scalar>(src + i * step, Dtype::BF16);
      break;
    case Dtype::F32:
      for (std::size_t i = 0; i < n; ++i) out[i] = load_element<Scalar>(src + i * step, Dtype::F32);
      break;
    case Dtype::F64:
      for (std::size_t i = 0; i < n; ++i) out[i] = load_element<Scalar>(src + i * step, Dtype::F64);
      break;
    case Dtype::I64:
      for (std::size_t i = 0; i < n; ++i) out[i] = load_element<Scalar>(src + i * step, Dtype::I64);
      break;
  }
}

/// Writes `value` as one element of dtype `dtype` at `p`.
template <class Scalar>
void store_element(std::uint8_t* p, Dtype dtype, Scalar value) noexcept {
  switch (dtype) {
    case Dtype::F16: {
      const auto bits =
          Eigen::numext::bit_cast<std::uint16_t>(Eigen::half(static_cast<float>(value)));
      std::memcpy(p, &bits, 2);
      break;
    }
    case Dtype::BF16: {
      const auto bits =
          Eigen::numext::bit_cast<std::uint16_t>(Eigen::bfloat16(static_cast<float>(value)));
      std::memcpy(p, &bits, 2);
      break;
    }
    case Dtype::F32: {
      const float f = static_cast<float>(value);
      std::memcpy(p, &f, 4);
      break;
    }
    case Dtype::F64: {
      const double d = static_cast<double>(value);
      std::memcpy(p, &d, 8);
      break;
    }
    case Dtype::I64:  // add_converted refuses it: integers go through add_indices
      break;
  }
}

}  // namespace

// --- dtypes ---------------------------------------------------------------------------

const char* dtype_name(Dtype dtype) noexcept {
  switch (dtype) {
    case Dtype::F16:
      return "F16";
    case Dtype::BF16:
      return "BF16";
    case Dtype::F32:
      return "F32";
    case Dtype::F64:
      return "F64";
    case Dtype::I64:
      return "I64";
  }
  return "?";
}

std::size_t dtype_size(Dtype dtype) noexcept {
  switch (dtype) {
    case Dtype::F16:
    case Dtype::BF16:
      return 2;
    case Dtype::F32:
      return 4;
    case Dtype::F64:
    case Dtype::I64:
      return 8;
  }
  return 0;
}

std::int64_t TensorInfo::numel() const noexcept {
  // Unsigned arithmetic: a TensorInfo built by hand may hold extents the reader would
  // refuse, and wrapping is defined where signed overflow is not.
  std::uint64_t n = 1;
  for (const std::int64_t d : shape) n *= static_cast<std::uint64_t>(d);
  return static_cast<std::int64_t>(n);
}

// --- TensorView -----------------------------------------------------------------------

TensorView::TensorView(const std::uint8_t* data, const TensorInfo& info)
    : data_(data), dtype_(info.dtype), shape_(info.shape), numel_(info.numel()), name_(info.name) {}

double TensorView::at(std::int64_t i) const {
  if (i < 0 || i >= numel_) {
    throw std::out_of_range(bfa::detail::concat("tensor '", shown(name_), "': element ", i,
                                                " is out of range [0, ", numel_, ")"));
  }
  return load_element<double>(data_ + static_cast<std::size_t>(i) * dtype_size(dtype_), dtype_);
}

void TensorView::convert(float* out) const {
  convert_all(data_, dtype_, numel_, out);
}

void TensorView::convert(double* out) const {
  convert_all(data_, dtype_, numel_, out);
}

// --- SafetensorsFile ------------------------------------------------------------------

/// The bytes of a file: a read-only private mapping, or an owned buffer.
struct SafetensorsFile::Storage {
  std::vector<std::uint8_t> owned;  ///< from_memory
  FileBuffer file;                  ///< load

  const std::uint8_t* data() const noexcept {
    return file.data() != nullptr ? file.data() : owned.data();
  }
  std::size_t size() const noexcept { return file.data() != nullptr ? file.size() : owned.size(); }
};

SafetensorsFile::SafetensorsFile(std::unique_ptr<Storage> storage, std::string name,
                                 const LoadOptions& options)
    : storage_(std::move(storage)), name_(std::move(name)) {
  Parsed parsed = validate(storage_->data(), storage_->size(), name_, options);
  data_ = storage_->data() + parsed.data_offset;
  data_size_ = storage_->size() - parsed.data_offset;
  tensors_ = std::move(parsed.tensors);
  metadata_ = std::move(parsed.metadata);
  for (std::size_t i = 0; i < tensors_.size(); ++i) index_.emplace(tensors_[i].name, i);
}

SafetensorsFile::SafetensorsFile(SafetensorsFile&&) noexcept = default;
SafetensorsFile& SafetensorsFile::operator=(SafetensorsFile&&) noexcept = default;
SafetensorsFile::~SafetensorsFile() = default;

SafetensorsFile SafetensorsFile::load(const std::string& path, const LoadOptions& options) {
  // The bytes are copied into memory (not mapped), so a file truncated or rewritten by
  // another process while it is in use cannot fault a later read (SIGBUS); a FIFO or
  // device is refused without blocking (read_regular_file). docs/reliability.md has the
  // cost measured against the former mapping.
  auto storage = std::make_unique<Storage>();
  storage->file = FileBuffer::read(path, "safetensors file");
  return SafetensorsFile(std::move(storage), path, options);
}

SafetensorsFile SafetensorsFile::from_memory(std::vector<std::uint8_t> bytes, std::string name,
                                             const LoadOptions& options) {
  auto storage = std::make_unique<Storage>();
  storage->owned = std::move(bytes);
  return SafetensorsFile(std::move(storage), std::move(name), options);
}

const TensorInfo* SafetensorsFile::find(std::string_view name) const noexcept {
  const auto it = index_.find(name);
  return it == index_.end() ? nullptr : &tensors_[it->second];
}

const TensorInfo& SafetensorsFile::at(std::string_view name) const {
  const TensorInfo* t = find(name);
  if (t == nullptr) refuse(name_, "has no tensor '", shown(name), "'");
  return *t;
}

TensorView SafetensorsFile::view(std::string_view name) const {
  const TensorInfo& t = at(name);
  return TensorView(data_ + t.begin, t);
}

std::vector<std::int64_t> SafetensorsFile::indices(std::string_view name) const {
  const TensorView v = view(name);
  std::vector<std::int64_t> out(static_cast<std::size_t>(v.numel()));
  if (v.dtype() == Dtype::I64) {
    if (!out.empty()) std::memcpy(out.data(), v.data(), out.size() * sizeof(std::int64_t));
    return out;
  }
  // Files written before I64 hold indices as floating-point numbers: each must be an
  // integer that a double represents exactly.
  constexpr double kExact = 9007199254740992.0;  // 2^53
  for (std::size_t i = 0; i < out.size(); ++i) {
    const double x = v.at(static_cast<std::int64_t>(i));
    if (!(std::floor(x) == x && std::abs(x) <= kExact))
      refuse(name_, "tensor '", shown(std::string(name)), "' (", dtype_name(v.dtype()), ") holds ",
             x, " at element ", i, ", which is not an index (an integer)");
    out[i] = static_cast<std::int64_t>(x);
  }
  return out;
}

// --- SafetensorsWriter ----------------------------------------------------------------

std::int64_t SafetensorsWriter::check_new(const std::string& name,
                                          const std::vector<std::int64_t>& shape) const {
  BFA_CHECK(valid_utf8(name), "safetensors tensor name is not valid UTF-8");
  BFA_CHECK(name != "__metadata__", "'__metadata__' is reserved and cannot name a tensor");
  BFA_CHECK(std::none_of(entries_.begin(), entries_.end(),
                         [&](const Entry& e) { return e.name == name; }),
            "tensor '", name, "' was already added");
  std::uint64_t product = 1;
  bool has_zero = false;
  for (const std::int64_t d : shape) {
    BFA_CHECK(d >= 0, "tensor '", name, "' has a negative extent in shape ", shape_text(shape));
    const auto u = static_cast<std::uint64_t>(d);
    if (u == 0) {
      has_zero = true;
      continue;
    }
    BFA_CHECK(product <= kInt64Max / u, "tensor '", name, "': element count of shape ",
              shape_text(shape), " overflows 64 bits");
    product *= u;
  }
  // The byte count (numel x 8 at most) must fit too; the bound is the reader's.
  BFA_CHECK(has_zero || product <= std::numeric_limits<std::size_t>::max() / 8, "tensor '", name,
            "': shape ", shape_text(shape), " is too large");
  return has_zero ? 0 : static_cast<std::int64_t>(product);
}

void SafetensorsWriter::add(std::string name, Dtype dtype, std::vector<std::int64_t> shape,
                            const void* data) {
  const std::int64_t numel = check_new(name, shape);
  BFA_CHECK(data != nullptr || numel == 0, "tensor '", name, "' has ", numel,
            " elements but its data pointer is null");
  const std::size_t nbytes = static_cast<std::size_t>(numel) * dtype_size(dtype);
  Entry e{std::move(name), dtype, std::move(shape), std::vector<std::uint8_t>(nbytes)};
  if (nbytes > 0) std::memcpy(e.bytes.data(), data, nbytes);
  entries_.push_back(std::move(e));
}

void SafetensorsWriter::add_indices(std::string name, const std::int64_t* data,
                                    std::vector<std::int64_t> shape) {
  add(std::move(name), Dtype::I64, std::move(shape), data);  // the host is little-endian
}

namespace {
template <class Scalar>
std::vector<std::uint8_t> encode(const Scalar* data, std::int64_t numel, Dtype dtype) {
  const std::size_t step = dtype_size(dtype);
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(numel) * step);
  for (std::size_t i = 0; i < static_cast<std::size_t>(numel); ++i) {
    store_element(bytes.data() + i * step, dtype, data[i]);
  }
  return bytes;
}
}  // namespace

void SafetensorsWriter::add_converted(std::string name, const float* data,
                                      std::vector<std::int64_t> shape, Dtype stored) {
  BFA_CHECK(stored != Dtype::I64, "tensor '", name,
            "': add_matrix stores floating-point values; write integers with add_indices");
  const std::int64_t numel = check_new(name, shape);
  BFA_CHECK(data != nullptr || numel == 0, "tensor '", name, "' has ", numel,
            " elements but its data pointer is null");
  entries_.push_back(Entry{std::move(name), stored, std::move(shape), encode(data, numel, stored)});
}

void SafetensorsWriter::add_converted(std::string name, const double* data,
                                      std::vector<std::int64_t> shape, Dtype stored) {
  BFA_CHECK(stored != Dtype::I64, "tensor '", name,
            "': add_matrix stores floating-point values; write integers with add_indices");
  const std::int64_t numel = check_new(name, shape);
  BFA_CHECK(data != nullptr || numel == 0, "tensor '", name, "' has ", numel,
            " elements but its data pointer is null");
  entries_.push_back(Entry{std::move(name), stored, std::move(shape), encode(data, numel, stored)});
}

void SafetensorsWriter::set_metadata(std::string key, std::string value) {
  BFA_CHECK(valid_utf8(key), "safetensors metadata key is not valid UTF-8");
  BFA_CHECK(valid_utf8(value), "safetensors metadata value for '", key, "' is not valid UTF-8");
  metadata_[std::move(key)] = std::move(value);
}

std::vector<std::uint8_t> SafetensorsWriter::to_bytes() const {
  nlohmann::ordered_json header = nlohmann::ordered_json::object();
  if (!metadata_.empty()) {
    nlohmann::ordered_json meta = nlohmann::ordered_json::object();
    for (const auto& [k, v] : metadata_) meta[k] = v;
    header["__metadata__"] = std::move(meta);
  }
  std::size_t offset = 0;
  for (const Entry& e : entries_) {
    nlohmann::ordered_json t = nlohmann::ordered_json::object();
    t["dtype"] = dtype_name(e.dtype);
    t["shape"] = e.shape;
    t["data_offsets"] = nlohmann::ordered_json::array({offset, offset + e.bytes.size()});
    header[e.name] = std::move(t);
    offset += e.bytes.size();
  }
  std::string text = header.dump();
  // Padding to a multiple of 8 keeps the data section 8-byte aligned in the file.
  text.append((8 - text.size() % 8) % 8, ' ');

  std::vector<std::uint8_t> out;
  out.reserve(8 + text.size() + offset);
  const std::uint64_t n = text.size();
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<std::uint8_t>(n >> (8 * i)));
  out.insert(out.end(), text.begin(), text.end());
  for (const Entry& e : entries_) out.insert(out.end(), e.bytes.begin(), e.bytes.end());
  return out;
}

void SafetensorsWriter::write(const std::string& path) const {
  write_file_atomically(path, to_bytes());
}

}  // namespace bfa::io
