#pragma once
/// @file io/file.hpp
/// The one place where bfa reads and writes whole files (docs/reliability.md).
///
/// Writes are atomic: the bytes go to a temporary file in the destination's directory,
/// which is flushed, fsynced and renamed over the destination, and the directory is
/// fsynced. A reader sees the old file or the new one, never a mix or a truncated file,
/// even when the writer is killed (kill -9) or the disk fills up; a failed write leaves
/// the previous file as it was and removes its temporary file. Every writer of the
/// library (safetensors, PNG, phase files) and of the CLI goes through
/// `write_file_atomically`.
///
/// Reads never block and never fault: `read_regular_file` opens with O_NONBLOCK and
/// refuses anything but a regular file (a FIFO, a device, a directory) before reading,
/// then copies the bytes into memory, so a file that another process truncates or
/// rewrites while it is read gives an IoError, not a SIGBUS.

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace bfa::io {

/// Replaces `path` with `size` bytes at `data`, atomically (see the file comment).
///
/// A symbolic link at `path` is replaced by a regular file (rename replaces the link,
/// not its target). The new file gets mode 0666 minus the umask, like a file created by
/// open(2); an existing file's mode is kept.
/// @throws IoError naming the path and the system's reason when the directory is not
///         writable, `path` is a directory, or a write, fsync or rename fails (ENOSPC,
///         EFBIG, EIO, ...); the previous file is then untouched.
void write_file_atomically(const std::string& path, const void* data, std::size_t size);

/// `write_file_atomically` of a byte vector or a string.
inline void write_file_atomically(const std::string& path, const std::vector<std::uint8_t>& bytes) {
  write_file_atomically(path, bytes.data(), bytes.size());
}
inline void write_file_atomically(const std::string& path, const std::string& text) {
  write_file_atomically(path, text.data(), text.size());
}

/// The whole content of a regular file.
/// @param what  what the file is, for messages ("box file", "safetensors file")
/// @param max_bytes  a larger file is refused before it is read
/// @throws IoError when the file cannot be opened, is not a regular file (FIFO, socket,
///         device, directory: refused without blocking), is larger than `max_bytes`, or
///         changes size while it is read.
std::vector<std::uint8_t> read_regular_file(const std::string& path, const char* what,
                                            std::size_t max_bytes = SIZE_MAX);

/// A file's bytes in their own anonymous memory (populated in one call rather than page
/// by page), for large files: what `SafetensorsFile::load` keeps.
/// @note Thread safety: immutable after construction; share freely.
class FileBuffer {
 public:
  FileBuffer() = default;
  FileBuffer(FileBuffer&& other) noexcept;
  FileBuffer& operator=(FileBuffer&& other) noexcept;
  FileBuffer(const FileBuffer&) = delete;
  FileBuffer& operator=(const FileBuffer&) = delete;
  ~FileBuffer();

  /// Reads `path` as `read_regular_file` does (same checks, same errors).
  static FileBuffer read(const std::string& path, const char* what,
                         std::size_t max_bytes = SIZE_MAX);

  const std::uint8_t* data() const noexcept { return data_; }
  std::size_t size() const noexcept { return size_; }

 private:
  std::uint8_t* data_ = nullptr;
  std::size_t size_ = 0;
};

/// Checks, before any work, that `output` can be written as a whole-file replacement
/// and is none of `inputs`: its directory exists and is writable, it is not a directory
/// or another non-regular file, and it does not name the same file as an input (same
/// device and inode, through links or another spelling of the path).
/// @param option  the option's name for messages ("--output")
/// @throws IoError saying which rule is broken, naming the option and both paths.
void check_output_path(const std::string& output, const std::vector<std::string>& inputs,
                       const char* option = "--output");

}  // namespace bfa::io
