/// @file io/safetensors_writer.cpp
/// `SafetensorsWriter` (io/safetensors.hpp): tensors checked as they are added, then the
/// header and the data section written as one file image.

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "bfa/io/file.hpp"
#include "bfa/io/safetensors.hpp"
#include "messages.hpp"
#include "safetensors_internal.hpp"

namespace bfa::io {
namespace {

using messages::shape_text;
using safetensors_internal::encode;
using safetensors_internal::kInt64Max;
using safetensors_internal::valid_utf8;

/// `data` may be null only for a tensor without elements (every add checks it).
void check_data(const std::string& name, const void* data, std::int64_t numel) {
  BFA_CHECK(data != nullptr || numel == 0, "tensor '", name, "' has ", numel,
            " elements but its data pointer is null");
}

/// add_matrix stores floating-point dtypes only.
void check_floating(const std::string& name, Dtype stored) {
  BFA_CHECK(stored != Dtype::I64, "tensor '", name,
            "': add_matrix stores floating-point values; write integers with add_indices");
}

}  // namespace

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
  check_data(name, data, numel);
  const std::size_t nbytes = static_cast<std::size_t>(numel) * dtype_size(dtype);
  Entry e{std::move(name), dtype, std::move(shape), std::vector<std::uint8_t>(nbytes)};
  if (nbytes > 0) std::memcpy(e.bytes.data(), data, nbytes);
  entries_.push_back(std::move(e));
}

void SafetensorsWriter::add_indices(std::string name, const std::int64_t* data,
                                    std::vector<std::int64_t> shape) {
  add(std::move(name), Dtype::I64, std::move(shape), data);  // the host is little-endian
}

void SafetensorsWriter::add_converted(std::string name, const float* data,
                                      std::vector<std::int64_t> shape, Dtype stored) {
  check_floating(name, stored);
  const std::int64_t numel = check_new(name, shape);
  check_data(name, data, numel);
  entries_.push_back(Entry{std::move(name), stored, std::move(shape), encode(data, numel, stored)});
}

void SafetensorsWriter::add_converted(std::string name, const double* data,
                                      std::vector<std::int64_t> shape, Dtype stored) {
  check_floating(name, stored);
  const std::int64_t numel = check_new(name, shape);
  check_data(name, data, numel);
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
