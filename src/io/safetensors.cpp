/// @file io/safetensors.cpp
/// `SafetensorsFile` (io/safetensors.hpp): a file's bytes, held in memory, validated once
/// (safetensors_header.cpp), then looked up by tensor name.

#include <cmath>
#include <cstdint>
#include <cstring>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "bfa/io/file.hpp"
#include "bfa/io/safetensors.hpp"
#include "messages.hpp"
#include "safetensors_internal.hpp"

namespace bfa::io {
namespace {

using messages::fail_in;
using messages::shown;
using safetensors_internal::Parsed;
using safetensors_internal::validate;

}  // namespace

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
  if (t == nullptr) fail_in(name_, "has no tensor '", shown(name), "'");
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
      fail_in(name_, "tensor '", shown(std::string(name)), "' (", dtype_name(v.dtype()), ") holds ",
              x, " at element ", i, ", which is not an index (an integer)");
    out[i] = static_cast<std::int64_t>(x);
  }
  return out;
}

}  // namespace bfa::io
