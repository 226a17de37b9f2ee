/// @file io/file.cpp
/// Whole-file reads that never block or fault, and atomic whole-file writes
/// (docs/reliability.md).
#include "bfa/io/file.hpp"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <string>
#include <utility>

#include "bfa/error.hpp"
#include "messages.hpp"

namespace bfa::io {
namespace {

using messages::shown;

std::string why(int err) {
  return std::strerror(err);
}

[[noreturn]] void io_fail(const std::string& path, const std::string& what) {
  bfa::detail::fail<IoError>(shown(path, 300) + ": " + what);
}

struct Fd {
  int fd = -1;
  ~Fd() {
    if (fd >= 0) ::close(fd);
  }
  int release() noexcept {
    const int f = fd;
    fd = -1;
    return f;
  }
};

/// The kind of a non-regular file, for messages.
const char* kind_of(mode_t mode) {
  if (S_ISDIR(mode)) return "a directory";
  if (S_ISFIFO(mode)) return "a FIFO";
  if (S_ISSOCK(mode)) return "a socket";
  if (S_ISCHR(mode)) return "a character device";
  if (S_ISBLK(mode)) return "a block device";
  if (S_ISLNK(mode)) return "a symbolic link";
  return "not a regular file";
}

/// "dir" and "name" of a path ("." for a bare name).
void split(const std::string& path, std::string& dir, std::string& name) {
  const std::size_t slash = path.rfind('/');
  if (slash == std::string::npos) {
    dir = ".";
    name = path;
  } else {
    dir = slash == 0 ? "/" : path.substr(0, slash);
    name = path.substr(slash + 1);
  }
}

/// What may be replaced at `path`: nothing, a regular file, or a symbolic link that does
/// not lead to a special file. Returns the mode to give the new file (0: the default).
mode_t check_target(const std::string& path) {
  if (path.empty()) io_fail(path, "an empty path cannot be written");
  std::string dir, name;
  split(path, dir, name);
  if (name.empty() || name == "." || name == "..")
    io_fail(path, "names a directory, not a file to write");
  struct stat dst {};
  if (::stat(dir.c_str(), &dst) != 0)
    io_fail(path, "cannot write: directory '" + shown(dir, 300) + "': " + why(errno));
  if (!S_ISDIR(dst.st_mode))
    io_fail(path, "cannot write: '" + shown(dir, 300) + "' is not a directory");
  if (::access(dir.c_str(), W_OK | X_OK) != 0)
    io_fail(path, "cannot write in directory '" + shown(dir, 300) + "': " + why(errno));
  struct stat st {};
  if (::lstat(path.c_str(), &st) != 0) {
    if (errno == ENOENT) return 0;
    io_fail(path, "cannot write: " + why(errno));
  }
  if (S_ISLNK(st.st_mode)) {
    // The link itself is replaced; refused when it leads to a special file (/dev/stdout,
    // a FIFO), which the caller surely meant to write into.
    struct stat target {};
    if (::stat(path.c_str(), &target) == 0 && !S_ISREG(target.st_mode))
      io_fail(path, std::string("is a symbolic link to ") + kind_of(target.st_mode) +
                        "; bfa writes regular files only (whole-file replacement)");
    return 0;
  }
  if (!S_ISREG(st.st_mode))
    io_fail(path, std::string("is ") + kind_of(st.st_mode) +
                      "; bfa writes regular files only (whole-file replacement)");
  if (::access(path.c_str(), W_OK) != 0) io_fail(path, "is not writable: " + why(errno));
  return st.st_mode & 07777;
}

std::atomic<unsigned> g_temp_counter{0};

}  // namespace

void write_file_atomically(const std::string& path, const void* data, std::size_t size) {
  BFA_CHECK(data != nullptr || size == 0, "write_file_atomically: null data with ", size, " bytes");
  const mode_t keep_mode = check_target(path);
  std::string dir, name;
  split(path, dir, name);

  // The temporary file: hidden, next to the target (same file system, so rename is
  // atomic), a unique name per process and call.
  Fd fd;
  std::string temp;
  for (int attempt = 0; fd.fd < 0; ++attempt) {
    temp = (dir == "/" ? "/" : dir + "/") + "." + name.substr(0, 180) + ".bfa-tmp." +
           std::to_string(::getpid()) + "." + std::to_string(g_temp_counter.fetch_add(1));
    fd.fd = ::open(temp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC | O_NOFOLLOW, 0666);
    if (fd.fd < 0 && (errno != EEXIST || attempt > 100))
      io_fail(path, "cannot create a temporary file in '" + shown(dir, 300) + "': " + why(errno));
  }
  const auto give_up = [&](const std::string& step, int err) {
    ::close(fd.release());
    ::unlink(temp.c_str());
    io_fail(path, "cannot write: " + step + ": " + why(err) + " (the previous file is unchanged)");
  };
  if (keep_mode != 0 && ::fchmod(fd.fd, keep_mode) != 0) give_up("fchmod", errno);
  const auto* p = static_cast<const char*>(data);
  std::size_t left = size;
  while (left > 0) {
    const ssize_t n = ::write(fd.fd, p, left);
    if (n < 0) {
      if (errno == EINTR) continue;
      give_up("write", errno);
    }
    if (n == 0) give_up("write", EIO);
    p += n;
    left -= static_cast<std::size_t>(n);
  }
  if (::fsync(fd.fd) != 0) give_up("fsync", errno);
  const int closing = fd.release();
  if (::close(closing) != 0) {
    const int err = errno;
    ::unlink(temp.c_str());
    io_fail(path, "cannot write: close: " + why(err) + " (the previous file is unchanged)");
  }
  if (::rename(temp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    ::unlink(temp.c_str());
    io_fail(path, "cannot write: rename: " + why(err) + " (the previous file is unchanged)");
  }
  // The rename itself made durable. Some file systems refuse fsync on a directory; the
  // new file is in place either way, so that is not an error.
  const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    (void)::fsync(dfd);
    ::close(dfd);
  }
}

namespace {

/// Opens and checks `path`, asks `allocate(size)` for room and reads the file into it.
template <class Allocate>
void read_into(const std::string& path, const char* what, std::size_t max_bytes,
               Allocate allocate) {
  // O_NONBLOCK: opening a FIFO (or a tty) for reading returns at once instead of waiting
  // for a writer; it is then refused by its type below.
  Fd fd;
  fd.fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK | O_NOCTTY);
  if (fd.fd < 0) io_fail(path, std::string("cannot open ") + what + ": " + why(errno));
  struct stat st {};
  if (::fstat(fd.fd, &st) != 0)
    io_fail(path, std::string("cannot stat ") + what + ": " + why(errno));
  if (!S_ISREG(st.st_mode))
    io_fail(path, std::string("is ") + kind_of(st.st_mode) + ", not a regular file (a " + what +
                      " must be a regular file)");
  const auto size = static_cast<std::size_t>(st.st_size);
  if (size > max_bytes)
    io_fail(path, std::string("is ") + std::to_string(size) + " bytes, more than the " +
                      std::to_string(max_bytes) + " a " + what + " may have");
  std::uint8_t* out = allocate(size);
  std::size_t done = 0;
  while (done < size) {
    const ssize_t n = ::pread(fd.fd, out + done, size - done, static_cast<off_t>(done));
    if (n < 0) {
      if (errno == EINTR) continue;
      io_fail(path, std::string("cannot read ") + what + ": " + why(errno));
    }
    if (n == 0)
      io_fail(path, std::string("shrank from ") + std::to_string(size) + " to " +
                        std::to_string(done) + " bytes while it was read (" + what +
                        " rewritten in place by another process?)");
    done += static_cast<std::size_t>(n);
  }
  char extra = 0;
  ssize_t more = 0;
  do {
    more = ::pread(fd.fd, &extra, 1, static_cast<off_t>(size));
  } while (more < 0 && errno == EINTR);
  if (more > 0)
    io_fail(path, std::string("grew beyond ") + std::to_string(size) +
                      " bytes while it was read (" + what +
                      " rewritten in place by another process?)");
}

}  // namespace

std::vector<std::uint8_t> read_regular_file(const std::string& path, const char* what,
                                            std::size_t max_bytes) {
  std::vector<std::uint8_t> bytes;
  read_into(path, what, max_bytes, [&](std::size_t size) {
    bytes.resize(size);
    return bytes.data();
  });
  return bytes;
}

FileBuffer::FileBuffer(FileBuffer&& other) noexcept
    : data_(std::exchange(other.data_, nullptr)), size_(std::exchange(other.size_, 0)) {}

FileBuffer& FileBuffer::operator=(FileBuffer&& other) noexcept {
  if (this != &other) {
    FileBuffer gone(std::move(*this));
    data_ = std::exchange(other.data_, nullptr);
    size_ = std::exchange(other.size_, 0);
  }
  return *this;
}

FileBuffer::~FileBuffer() {
  if (data_ != nullptr) ::munmap(data_, size_);
}

FileBuffer FileBuffer::read(const std::string& path, const char* what, std::size_t max_bytes) {
  FileBuffer out;
  read_into(path, what, max_bytes, [&](std::size_t size) -> std::uint8_t* {
    if (size == 0) return nullptr;
    // Anonymous memory, populated in one call: a page fault per 4 KiB page would cost
    // more than the read itself on some virtual machines.
    void* p = ::mmap(nullptr, size, PROT_READ | PROT_WRITE,
                     MAP_PRIVATE | MAP_ANONYMOUS | MAP_POPULATE, -1, 0);
    if (p == MAP_FAILED)
      io_fail(path, "cannot allocate " + std::to_string(size) + " bytes to read it: " + why(errno));
    out.data_ = static_cast<std::uint8_t*>(p);
    out.size_ = size;
    return out.data_;
  });
  return out;
}

void check_output_path(const std::string& output, const std::vector<std::string>& inputs,
                       const char* option) {
  const std::string opt = option;
  try {
    (void)check_target(output);
  } catch (const IoError& e) {
    bfa::detail::fail<IoError>(opt + " " + e.what());
  }
  struct stat out_follow {
  }, out_link{};
  const bool have_follow = ::stat(output.c_str(), &out_follow) == 0;
  const bool have_link = ::lstat(output.c_str(), &out_link) == 0;
  if (!have_follow && !have_link) return;
  for (const std::string& in : inputs) {
    if (in.empty()) continue;
    struct stat a {
    }, b{};
    const bool same_follow = have_follow && ::stat(in.c_str(), &a) == 0 &&
                             a.st_dev == out_follow.st_dev && a.st_ino == out_follow.st_ino;
    const bool same_link = have_link && ::lstat(in.c_str(), &b) == 0 &&
                           b.st_dev == out_link.st_dev && b.st_ino == out_link.st_ino;
    if (same_follow || same_link)
      bfa::detail::fail<IoError>(opt + " '" + shown(output, 300) +
                                 "' is the same file as the input '" + shown(in, 300) +
                                 "': writing it would replace the input; choose another path");
  }
}

}  // namespace bfa::io
