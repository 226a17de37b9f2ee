#pragma once
/// @file io/safetensors.hpp
/// Validated safetensors reader and writer (docs/file-formats.md).
///
/// A safetensors file is an 8-byte little-endian header length N, N bytes of UTF-8 JSON
/// describing every tensor (dtype, shape, byte range in the data section), then the raw
/// little-endian data. The reader trusts none of it: every rule of docs/file-formats.md is checked
/// in `load` / `from_memory`, so a `SafetensorsFile` that exists is one whose every tensor
/// lies inside its bytes, and no later accessor can read out of bounds. The rules and the
/// choices made where the format is silent are listed in docs/file-formats.md.
///
/// Readable dtypes are F16, BF16, F32 and F64 (what PyTorch heads are trained in) and
/// I64 (kept indices, torch.int64); the other standard dtypes are recognised and refused
/// by name.

#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include "bfa/error.hpp"
#include "bfa/tensor.hpp"

namespace bfa::io {

/// The element types the reader can convert to float / double. I64 (token indices) is
/// converted too, exactly up to 2^53; `SafetensorsFile::indices` reads it exactly.
enum class Dtype { F16, BF16, F32, F64, I64 };

/// The safetensors name of a dtype: "F16", "BF16", "F32", "F64", "I64".
const char* dtype_name(Dtype dtype) noexcept;

/// Bytes per element: 2, 2, 4, 8, 8.
std::size_t dtype_size(Dtype dtype) noexcept;

/// One entry of the header, after validation.
struct TensorInfo {
  std::string name;
  Dtype dtype = Dtype::F32;
  std::vector<std::int64_t> shape;  ///< every extent >= 0; empty for a scalar
  std::size_t begin = 0;            ///< first byte, relative to the data section
  std::size_t end = 0;              ///< one past the last byte (begin == end: zero-size)

  /// Product of the extents (1 for a scalar, 0 when an extent is 0).
  std::int64_t numel() const noexcept;
};

/// Limits applied while a file is validated.
struct LoadOptions {
  /// Largest accepted header (JSON) length in bytes; a larger declared length is refused
  /// before anything is read, so a corrupt length cannot make the reader allocate.
  std::size_t max_header_bytes = 100'000'000;
};

class SafetensorsFile;

/// Zero-copy, typed view of one tensor's bytes inside a `SafetensorsFile`.
///
/// Elements are read one at a time with memcpy (the data section has no alignment
/// guarantee) and converted to float or double; F16/BF16 go through Eigen::half /
/// Eigen::bfloat16. A view stays valid as long as the file it came from (or the object
/// that file was moved into) is alive.
/// @note Thread safety: read-only; share freely.
class TensorView {
 public:
  TensorView() = default;

  const std::string& name() const noexcept { return name_; }
  Dtype dtype() const noexcept { return dtype_; }
  const std::vector<std::int64_t>& shape() const noexcept { return shape_; }
  std::int64_t numel() const noexcept { return numel_; }
  /// The raw little-endian bytes (numel() * dtype_size(dtype()) of them, any alignment).
  const std::uint8_t* data() const noexcept { return data_; }
  std::size_t size_bytes() const noexcept {
    return static_cast<std::size_t>(numel_) * dtype_size(dtype_);
  }

  /// Element i of the flattened (row-major) tensor, converted to double.
  /// @throws std::out_of_range when i is not in [0, numel()).
  double at(std::int64_t i) const;

  /// Converts all numel() elements, in row-major order, into `out`.
  /// @tparam Scalar  float or double
  /// @param[out] out  room for numel() values (caller-owned)
  template <class Scalar>
  void copy_to(Scalar* out) const {
    static_assert(std::is_same_v<Scalar, float> || std::is_same_v<Scalar, double>,
                  "TensorView::copy_to converts to float or double");
    convert(out);
  }

 private:
  friend class SafetensorsFile;
  TensorView(const std::uint8_t* data, const TensorInfo& info);

  void convert(float* out) const;
  void convert(double* out) const;

  const std::uint8_t* data_ = nullptr;
  Dtype dtype_ = Dtype::F32;
  std::vector<std::int64_t> shape_;
  std::int64_t numel_ = 0;
  std::string name_;
};

/// A validated safetensors file: its tensor table, its metadata, and its bytes, read
/// into memory (`load`) or handed over (`from_memory`).
///
/// Every rule of docs/file-formats.md is checked before the object exists; a violation is a
/// `bfa::FormatError` whose message starts with the file's name and states the rule.
/// @note Thread safety: immutable after construction; concurrent reads are safe.
class SafetensorsFile {
 public:
  /// Reads `path` into memory and validates it.
  /// @throws IoError when the file cannot be opened, is not a regular file (a FIFO or a
  ///         device is refused without blocking), or changes size while it is read;
  ///         FormatError when it breaks the format.
  /// @note The bytes are a private copy: another process truncating or rewriting the
  ///       file afterwards changes nothing here (no mapping, no SIGBUS). The cost is one
  ///       copy of the file (docs/reliability.md).
  static SafetensorsFile load(const std::string& path, const LoadOptions& options = {});

  /// Validates an in-memory image of a file and keeps the bytes.
  /// @param name  used as the file name in every error message
  /// @throws FormatError when the bytes break the format.
  static SafetensorsFile from_memory(std::vector<std::uint8_t> bytes, std::string name = "<memory>",
                                     const LoadOptions& options = {});

  SafetensorsFile(SafetensorsFile&&) noexcept;
  SafetensorsFile& operator=(SafetensorsFile&&) noexcept;
  SafetensorsFile(const SafetensorsFile&) = delete;
  SafetensorsFile& operator=(const SafetensorsFile&) = delete;
  ~SafetensorsFile();

  /// The path given to `load`, or the name given to `from_memory`.
  const std::string& name() const noexcept { return name_; }

  /// All tensors in file order: sorted by data offset (ties, which only zero-size
  /// tensors can have, keep header order).
  const std::vector<TensorInfo>& tensors() const noexcept { return tensors_; }

  /// The tensor called `name`, or nullptr.
  const TensorInfo* find(std::string_view name) const noexcept;

  /// The tensor called `name`.
  /// @throws FormatError naming the file and the missing tensor.
  const TensorInfo& at(std::string_view name) const;

  /// The header's `__metadata__` (string to string; empty when absent).
  const std::map<std::string, std::string>& metadata() const noexcept { return metadata_; }

  /// A zero-copy typed view of tensor `name`.
  /// @throws FormatError when there is no such tensor.
  TensorView view(std::string_view name) const;

  /// Tensor `name` converted to a row-major matrix of `Scalar` (float or double).
  ///
  /// Shape [d0, d1, …, dk] becomes d0 x (d1·…·dk): a 2-D tensor keeps its shape, an
  /// N-D tensor folds its trailing axes into columns (tokens [H, W, D] -> H x W·D), a 1-D
  /// tensor [n] becomes a column n x 1 (a bias b of y = W x + b), a scalar becomes 1 x 1.
  /// @throws FormatError when there is no such tensor.
  template <class Scalar>
  RowMatrixX<Scalar> matrix(std::string_view name) const {
    static_assert(std::is_same_v<Scalar, float> || std::is_same_v<Scalar, double>,
                  "SafetensorsFile::matrix converts to float or double");
    const TensorView v = view(name);
    const auto& shape = v.shape();
    // Validation guarantees that the product of the non-zero extents fits in int64, so
    // these products cannot overflow even when d0 == 0.
    const Index rows = shape.empty() ? 1 : static_cast<Index>(shape[0]);
    Index cols = 1;
    for (std::size_t i = 1; i < shape.size(); ++i) cols *= static_cast<Index>(shape[i]);
    RowMatrixX<Scalar> m(rows, cols);
    v.copy_to(m.data());
    return m;
  }

  /// Tensor `name` (any shape, flattened row-major) as exact integers: an I64 tensor as
  /// stored; a floating-point tensor (index files written before I64, such as `kept` F64
  /// of `bfa prune --output`) when every element is an integer of magnitude ≤ 2^53.
  /// @throws FormatError when there is no such tensor or an element is not an integer.
  std::vector<std::int64_t> indices(std::string_view name) const;

 private:
  struct Storage;
  SafetensorsFile(std::unique_ptr<Storage> storage, std::string name, const LoadOptions& options);

  std::unique_ptr<Storage> storage_;
  std::string name_;
  const std::uint8_t* data_ = nullptr;  ///< first byte of the data section
  std::size_t data_size_ = 0;
  std::vector<TensorInfo> tensors_;
  std::map<std::string, std::size_t, std::less<>> index_;  ///< name -> position in tensors_
  std::map<std::string, std::string> metadata_;
};

/// Builds a safetensors file in memory and writes it.
///
/// The header is compact JSON (metadata first when there is any, then the tensors in
/// insertion order, each as {"dtype", "shape", "data_offsets"}), padded with spaces so
/// its length is a multiple of 8; the data section holds the tensors in insertion order,
/// back to back. What it writes is accepted by `SafetensorsFile` and by the reference
/// readers.
/// @note Thread safety: not synchronised; one writer per thread.
class SafetensorsWriter {
 public:
  /// Adds a tensor from raw little-endian bytes (numel x dtype_size(dtype) of them,
  /// copied now; any alignment).
  /// @throws InvalidArgument on a duplicate or reserved name, a name that is not valid
  ///         UTF-8, a negative extent, an element count that overflows, or a null `data`
  ///         with a non-zero element count.
  void add(std::string name, Dtype dtype, std::vector<std::int64_t> shape, const void* data);

  /// Adds a tensor from float or double values, converted to `stored` (F16/BF16 round to
  /// nearest even; I64 is refused: use add_indices).
  /// @param data  numel values in row-major order (caller-owned, read now)
  /// @throws InvalidArgument as `add`.
  template <class Scalar>
  void add_matrix(std::string name, const Scalar* data, std::vector<std::int64_t> shape,
                  Dtype stored = Dtype::F32) {
    static_assert(std::is_same_v<Scalar, float> || std::is_same_v<Scalar, double>,
                  "SafetensorsWriter::add_matrix takes float or double");
    add_converted(std::move(name), data, std::move(shape), stored);
  }

  /// Adds an I64 tensor of integers (token indices), stored exactly.
  /// @throws InvalidArgument as `add`.
  void add_indices(std::string name, const std::int64_t* data, std::vector<std::int64_t> shape);

  /// Sets `__metadata__[key] = value` (replacing an earlier value).
  /// @throws InvalidArgument when key or value is not valid UTF-8.
  void set_metadata(std::string key, std::string value);

  /// The complete file image.
  std::vector<std::uint8_t> to_bytes() const;

  /// Writes `to_bytes()` to `path`, atomically (io::write_file_atomically): readers see
  ///         the previous file or the new one, never a partial one.
  /// @throws IoError when the file cannot be written; the previous file is then
  ///         unchanged and no temporary file is left.
  void write(const std::string& path) const;

 private:
  struct Entry {
    std::string name;
    Dtype dtype;
    std::vector<std::int64_t> shape;
    std::vector<std::uint8_t> bytes;
  };

  /// Checks name and shape and returns the element count.
  std::int64_t check_new(const std::string& name, const std::vector<std::int64_t>& shape) const;
  void add_converted(std::string name, const float* data, std::vector<std::int64_t> shape,
                     Dtype stored);
  void add_converted(std::string name, const double* data, std::vector<std::int64_t> shape,
                     Dtype stored);

  std::vector<Entry> entries_;
  std::map<std::string, std::string> metadata_;
};

}  // namespace bfa::io
