/// @file io/safetensors_header.cpp
/// The safetensors reader's validation (docs/file-formats.md): the header's JSON against
/// the format's schema, then every tensor's dtype, shape and byte range against the file.
///
/// The header is parsed with nlohmann-json's SAX interface rather than into a DOM: the
/// DOM parser keeps the last of two equal keys silently, while a SAX handler sees every
/// key and can refuse duplicates; it also stops at the first event that does not fit the
/// schema, so a hostile header (deep nesting, huge arrays of the wrong type) costs no
/// more than reading it once.

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <iterator>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "bfa/io/safetensors.hpp"
#include "messages.hpp"
#include "safetensors_internal.hpp"

namespace bfa::io {
namespace {

using messages::fail_in;
using messages::shape_text;
using messages::shown;
using safetensors_internal::kInt64Max;
using safetensors_internal::Parsed;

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

/// Parses the header text, enforcing the JSON-level rules.
HeaderSax parse_header(const std::uint8_t* h, std::size_t n, const std::string& file) {
  if (n == 0) fail_in(file, "header is empty (length 0); it must hold a JSON object");
  const std::size_t bad = find_invalid_utf8(h, n);
  if (bad != std::string::npos) {
    fail_in(file, "header is not valid UTF-8 (byte ", hex_byte(h[bad]), " at header byte ", bad,
            ")");
  }
  // nlohmann's lexer takes a raw NUL for the end of the input, so `{...}\0 garbage }`
  // would parse as `{...}`; JSON allows no raw NUL anywhere, so refuse it first.
  if (const void* nul = std::memchr(h, 0, n)) {
    fail_in(file, "header has a NUL byte at header byte ",
            static_cast<const std::uint8_t*>(nul) - h, " (JSON allows none)");
  }
  // nlohmann would also skip leading whitespace and a byte-order mark; the reference
  // reader requires the header to start with the object.
  if (h[0] == ' ' || h[0] == '\t' || h[0] == '\n' || h[0] == '\r' || h[0] == 0xEF) {
    fail_in(file, "header starts with byte ", hex_byte(h[0]), "; it must start with '{'");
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
    fail_in(file, "header is not valid JSON: ", shown(e.what(), 400));
  }
  if (!ok) fail_in(file, sax.error.empty() ? std::string("header is not valid JSON") : sax.error);
  if (h[len - 1] != '}') {
    // The strict parse skipped JSON whitespace other than spaces after the object.
    fail_in(file, "header has data after the JSON object (byte ", hex_byte(h[len - 1]),
            "); only spaces may follow it");
  }
  return sax;
}

}  // namespace

namespace safetensors_internal {

bool valid_utf8(const std::string& s) {
  return find_invalid_utf8(reinterpret_cast<const std::uint8_t*>(s.data()), s.size()) ==
         std::string::npos;
}

Parsed validate(const std::uint8_t* bytes, std::size_t size, const std::string& file,
                const LoadOptions& options) {
  if (size < 8) {
    fail_in(file, "file has ", size,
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
    fail_in(file, "not a safetensors file: its first 8 bytes, read as the header length, give ", n,
            n > size - 8 ? bfa::detail::concat(", more than the file's ", size, " bytes")
                         : bfa::detail::concat(", above the cap of ", options.max_header_bytes),
            ", and no JSON header ('{') follows them");
  }
  if (n > options.max_header_bytes) {
    fail_in(file, "header length ", n, " exceeds the cap of ", options.max_header_bytes,
            " bytes (LoadOptions::max_header_bytes)");
  }
  if (n > size - 8) fail_in(file, "header length ", n, " exceeds the file (", size, " bytes)");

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
        fail_in(file, "tensor '", shown(name), "': dtype ", shown(raw.dtype),
                " is not supported (F16, BF16, F32, F64, I64 are)");
      }
      fail_in(file, "tensor '", shown(name), "': unknown dtype '", shown(raw.dtype), "'");
    }

    // Every reshape of the tensor (matrix() folds trailing axes) must have representable
    // extents, so the product is taken over the non-zero extents even when one is 0.
    std::uint64_t product = 1;
    bool has_zero = false;
    for (const std::uint64_t d : raw.shape) {
      if (d > kInt64Max) {
        fail_in(file, "tensor '", shown(name), "': shape entry ", d, " exceeds 2^63 - 1");
      }
      if (d == 0) {
        has_zero = true;
      } else if (product > kInt64Max / d) {
        fail_in(file, "tensor '", shown(name), "': element count of shape ", shape_text(raw.shape),
                " overflows 64 bits");
      } else {
        product *= d;
      }
    }
    const std::uint64_t numel = has_zero ? 0 : product;
    const std::uint64_t esize = dtype_size(*dtype);
    if (numel > std::numeric_limits<std::uint64_t>::max() / esize ||
        numel * esize > std::numeric_limits<std::size_t>::max()) {
      fail_in(file, "tensor '", shown(name), "': byte size of shape ", shape_text(raw.shape), " x ",
              shown(raw.dtype), " overflows 64 bits");
    }
    const std::uint64_t nbytes = numel * esize;

    const std::uint64_t begin = raw.offsets[0];
    const std::uint64_t end = raw.offsets[1];
    if (begin > end) {
      fail_in(file, "tensor '", shown(name), "': data_offsets [", begin, ", ", end,
              "] are reversed (begin > end)");
    }
    if (end > data_size) {
      fail_in(file, "tensor '", shown(name), "': data_offsets [", begin, ", ", end,
              "] run past the end of the data section (", data_size, " bytes)");
    }
    if (end - begin != nbytes) {
      fail_in(file, "tensor '", shown(name), "' has ", end - begin, " bytes but shape ",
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
        fail_in(file, "tensor '", shown(t.name),
                "' is the first in the data section but starts at byte ", t.begin,
                "; the data must start at 0");
      }
      fail_in(file, "hole in the data section: bytes [", cursor, ", ", t.begin,
              ") lie between tensor '", shown(previous->name), "' and tensor '", shown(t.name),
              "' and belong to no tensor");
    }
    if (t.begin < cursor) {
      fail_in(file, "tensor '", shown(t.name), "' (bytes [", t.begin, ", ", t.end,
              ")) overlaps tensor '", shown(previous->name), "' (bytes [", previous->begin, ", ",
              previous->end, "))");
    }
    cursor = t.end;
    previous = &t;
  }
  if (cursor != data_size) {
    fail_in(file, "the tensors end at byte ", cursor, " but the data section has ", data_size,
            " bytes (", data_size - cursor, " trailing bytes)");
  }
  return out;
}

}  // namespace safetensors_internal
}  // namespace bfa::io
