// bfa/io/file.hpp and the writers and readers built on it (docs/reliability.md): atomic
// writes that keep the previous file on failure and never leave a truncated one, outputs
// that name an input, symbolic links, FIFOs and files truncated while in use.
#include "bfa/io/file.hpp"

#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <thread>
#include <vector>

#include "bfa/annotate.hpp"
#include "bfa/io/safetensors.hpp"
#include "bfa/io/tokens.hpp"
#if BFA_TEST_VIZ  // the PNG writer and reader, where the pictures are built (BFA_VIZ)
#include "bfa/viz.hpp"
#endif

namespace {

namespace fs = std::filesystem;
using bfa::IoError;
using bfa::io::SafetensorsFile;
using bfa::io::SafetensorsWriter;
using Bytes = std::vector<std::uint8_t>;

fs::path scratch(const std::string& name) {
  const char* env = std::getenv("BFA_TEST_TMP");
  fs::path dir = env != nullptr && *env ? fs::path(env) : fs::path(::testing::TempDir());
  dir /= "file_test_" + name + "_" + std::to_string(::getpid());
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

Bytes read_all(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return Bytes(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

/// Names in `dir` other than `keep` (temporary files left behind show up here).
std::vector<std::string> others(const fs::path& dir, const std::vector<std::string>& keep) {
  std::vector<std::string> out;
  for (const auto& e : fs::directory_iterator(dir)) {
    const std::string n = e.path().filename().string();
    if (std::find(keep.begin(), keep.end(), n) == keep.end()) out.push_back(n);
  }
  return out;
}

/// A writer with one F32 tensor of n values all equal to `value`.
SafetensorsWriter writer_of(std::size_t n, float value) {
  SafetensorsWriter w;
  std::vector<float> v(n, value);
  w.add_matrix("x", v.data(), {static_cast<std::int64_t>(n)});
  return w;
}

/// Runs `body` in a child process whose file-size limit is `limit` bytes (SIGXFSZ
/// ignored, so a write beyond it fails with EFBIG as on a full disk) and returns the
/// child's exit status: 0 when `body` threw IoError, 1 when it returned, 2 otherwise.
template <class Body>
int with_file_size_limit(rlim_t limit, Body body) {
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::signal(SIGXFSZ, SIG_IGN);
    rlimit r{limit, limit};
    ::setrlimit(RLIMIT_FSIZE, &r);
    try {
      body();
    } catch (const IoError&) {
      ::_exit(0);
    } catch (...) {
      ::_exit(2);
    }
    ::_exit(1);
  }
  int status = 0;
  ::waitpid(pid, &status, 0);
  return WIFEXITED(status) ? WEXITSTATUS(status) : 100 + WTERMSIG(status);
}

TEST(AtomicWrite, ReplacesTheFileAndLeavesNoTemporary) {
  const fs::path dir = scratch("replace");
  const std::string path = (dir / "out.bin").string();
  bfa::io::write_file_atomically(path, std::string("first"));
  bfa::io::write_file_atomically(path, std::string("second, longer"));
  const Bytes b = read_all(path);
  EXPECT_EQ(std::string(b.begin(), b.end()), "second, longer");
  EXPECT_TRUE(others(dir, {"out.bin"}).empty());
  fs::remove_all(dir);
}

TEST(AtomicWrite, KeepsTheModeOfTheFileItReplaces) {
  const fs::path dir = scratch("mode");
  const std::string path = (dir / "out.bin").string();
  bfa::io::write_file_atomically(path, std::string("a"));
  ASSERT_EQ(::chmod(path.c_str(), 0640), 0);
  bfa::io::write_file_atomically(path, std::string("b"));
  struct stat st {};
  ASSERT_EQ(::stat(path.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0640u);
  fs::remove_all(dir);
}

// A full disk (simulated by the file-size limit, which fails write() with EFBIG like
// ENOSPC): the previous good file stays as it was and no temporary file is left. Before
// the fix the writer truncated the destination first and removed it on failure.
TEST(AtomicWrite, AFailedWriteKeepsThePreviousFileAndLeavesNoTemporary) {
  const fs::path dir = scratch("full");
  const std::string path = (dir / "heads.safetensors").string();
  writer_of(16, 1.0f).write(path);
  const Bytes before = read_all(path);
  ASSERT_FALSE(before.empty());
  // 64 KiB of data with a 16 KiB limit: the write fails half-way.
  EXPECT_EQ(with_file_size_limit(16 << 10, [&] { writer_of(16 << 10, 2.0f).write(path); }), 0);
  EXPECT_EQ(read_all(path), before);
  EXPECT_TRUE(others(dir, {"heads.safetensors"}).empty());
#if BFA_TEST_VIZ
  // The same through the PNG writer.
  const std::string png = (dir / "p.png").string();
  bfa::viz::write_png(png, bfa::viz::Image(4, 4));
  const Bytes png_before = read_all(png);
  EXPECT_EQ(with_file_size_limit(png_before.size() + 10,
                                 [&] {
                                   bfa::viz::Image noisy(400, 400);
                                   for (std::size_t i = 0; i < noisy.rgb.size(); ++i)
                                     noisy.rgb[i] = static_cast<std::uint8_t>(i * 7919u >> 3);
                                   bfa::viz::write_png(png, noisy);
                                 }),
            0);
  EXPECT_EQ(read_all(png), png_before);
  EXPECT_TRUE(others(dir, {"heads.safetensors", "p.png"}).empty());
#endif
  fs::remove_all(dir);
}

// kill -9 while writing, many times: the destination is always a complete file, the old
// one or the new one (a truncated safetensors file would fail validation).
TEST(AtomicWrite, KillDuringWritesNeverLeavesATruncatedFile) {
  const fs::path dir = scratch("kill");
  const std::string path = (dir / "big.safetensors").string();
  writer_of(1 << 18, 0.5f).write(path);
  for (int round = 0; round < 6; ++round) {
    const pid_t pid = ::fork();
    if (pid == 0) {
      const SafetensorsWriter w = writer_of(std::size_t(1) << 21, float(round));  // 8 MiB
      for (;;) w.write(path);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(40 + 37 * round));
    ::kill(pid, SIGKILL);
    ::waitpid(pid, nullptr, 0);
    const SafetensorsFile f = SafetensorsFile::load(path);  // throws if truncated
    const auto n = f.at("x").numel();
    EXPECT_TRUE(n == (1 << 18) || n == (1 << 21)) << n;
  }
  fs::remove_all(dir);
}

TEST(AtomicWrite, UnwritableOrSpecialDestinationsAreRefusedWithTheReason) {
  const fs::path dir = scratch("special");
  EXPECT_THROW(bfa::io::write_file_atomically((dir / "missing" / "x").string(), std::string("a")),
               IoError);
  EXPECT_THROW(bfa::io::write_file_atomically(dir.string(), std::string("a")), IoError);
  EXPECT_THROW(bfa::io::write_file_atomically((dir / "").string(), std::string("a")), IoError);
  const std::string fifo = (dir / "fifo").string();
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  try {
    bfa::io::write_file_atomically(fifo, std::string("a"));
    ADD_FAILURE() << "a FIFO was replaced";
  } catch (const IoError& e) {
    EXPECT_NE(std::string(e.what()).find("a FIFO"), std::string::npos) << e.what();
  }
  // A link to a special file (like /dev/stdout) is refused too, not replaced.
  const std::string link = (dir / "to-fifo").string();
  ASSERT_EQ(::symlink(fifo.c_str(), link.c_str()), 0);
  EXPECT_THROW(bfa::io::write_file_atomically(link, std::string("a")), IoError);
  EXPECT_TRUE(fs::is_symlink(link));
  fs::remove_all(dir);
}

// The documented choice for a symbolic link to a regular file: the link is replaced by
// the new file (what rename does), its target is left alone.
TEST(AtomicWrite, ASymlinkIsReplacedAndItsTargetKept) {
  const fs::path dir = scratch("symlink");
  const std::string target = (dir / "target.bin").string();
  const std::string link = (dir / "link.bin").string();
  bfa::io::write_file_atomically(target, std::string("precious"));
  ASSERT_EQ(::symlink(target.c_str(), link.c_str()), 0);
  bfa::io::write_file_atomically(link, std::string("new"));
  EXPECT_FALSE(fs::is_symlink(link));
  const Bytes t = read_all(target), l = read_all(link);
  EXPECT_EQ(std::string(t.begin(), t.end()), "precious");
  EXPECT_EQ(std::string(l.begin(), l.end()), "new");
  fs::remove_all(dir);
}

TEST(CheckOutputPath, AnOutputThatIsAnInputIsRefused) {
  const fs::path dir = scratch("same");
  const std::string in = (dir / "tokens.safetensors").string();
  bfa::io::write_file_atomically(in, std::string("x"));
  const std::string hard = (dir / "hard.safetensors").string();
  ASSERT_EQ(::link(in.c_str(), hard.c_str()), 0);
  const std::string soft = (dir / "soft.safetensors").string();
  ASSERT_EQ(::symlink(in.c_str(), soft.c_str()), 0);
  const std::string other = (dir / "other.safetensors").string();
  for (const std::string& out : {in, (dir / "." / "tokens.safetensors").string(), hard, soft}) {
    try {
      bfa::io::check_output_path(out, {"unrelated", in});
      ADD_FAILURE() << out << " was accepted as output for input " << in;
    } catch (const IoError& e) {
      EXPECT_NE(std::string(e.what()).find("is the same file as the input"), std::string::npos)
          << e.what();
      EXPECT_NE(std::string(e.what()).find("--output"), std::string::npos) << e.what();
    }
  }
  EXPECT_NO_THROW(bfa::io::check_output_path(other, {in}));
  EXPECT_THROW(bfa::io::check_output_path((dir / "no" / "x").string(), {in}), IoError);
  EXPECT_THROW(bfa::io::check_output_path(dir.string(), {in}), IoError);
  fs::remove_all(dir);
}

// Opening a FIFO for reading blocks until a writer comes; every reader must refuse it
// at once instead. Run in a child with an alarm so that a regression fails, not hangs.
TEST(Readers, AFifoIsRefusedWithoutBlocking) {
  const fs::path dir = scratch("fifo");
  const std::string fifo = (dir / "p").string();
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  const auto refused_promptly = [&](auto load) {
    const pid_t pid = ::fork();
    if (pid == 0) {
      ::alarm(10);
      try {
        load();
      } catch (const IoError& e) {
        ::_exit(std::string(e.what()).find("a FIFO") != std::string::npos ? 0 : 3);
      } catch (...) {
        ::_exit(2);
      }
      ::_exit(1);
    }
    int status = 0;
    ::waitpid(pid, &status, 0);
    return WIFEXITED(status) ? WEXITSTATUS(status) : 100 + WTERMSIG(status);
  };
  EXPECT_EQ(refused_promptly([&] { SafetensorsFile::load(fifo); }), 0);
  EXPECT_EQ(refused_promptly([&] { bfa::io::load_tokens<float>(fifo); }), 0);
  EXPECT_EQ(refused_promptly([&] { bfa::load_boxes(fifo); }), 0);
  EXPECT_EQ(refused_promptly([&] { bfa::load_phase_intervals(fifo); }), 0);
#if BFA_TEST_VIZ
  EXPECT_EQ(refused_promptly([&] { bfa::viz::read_png(fifo); }), 0);
#endif
  EXPECT_THROW(bfa::io::read_regular_file("/dev/null", "file"), IoError);  // a device
  fs::remove_all(dir);
}

// A file truncated by another process after loading: the loaded object keeps its bytes
// (a mapping would make the next read die of SIGBUS). In a child, so that a regression
// fails this test only.
TEST(Readers, AFileTruncatedAfterLoadingIsStillReadInFull) {
  const fs::path dir = scratch("truncate");
  const std::string path = (dir / "t.safetensors").string();
  writer_of(1 << 16, 3.0f).write(path);
  const pid_t pid = ::fork();
  if (pid == 0) {
    const SafetensorsFile f = SafetensorsFile::load(path);
    ::truncate(path.c_str(), 0);
    const auto v = f.view("x");
    double sum = 0;
    for (std::int64_t i = 0; i < v.numel(); ++i) sum += v.at(i);
    ::_exit(sum == 3.0 * (1 << 16) ? 0 : 1);
  }
  int status = 0;
  ::waitpid(pid, &status, 0);
  ASSERT_TRUE(WIFEXITED(status)) << "killed by signal " << WTERMSIG(status);
  EXPECT_EQ(WEXITSTATUS(status), 0);
  fs::remove_all(dir);
}

TEST(Readers, ReadRegularFileRefusesDirectoriesAndOversizedFiles) {
  const fs::path dir = scratch("regular");
  EXPECT_THROW(bfa::io::read_regular_file(dir.string(), "file"), IoError);
  const std::string path = (dir / "f").string();
  bfa::io::write_file_atomically(path, std::string(100, 'a'));
  EXPECT_EQ(bfa::io::read_regular_file(path, "file").size(), 100u);
  EXPECT_THROW(bfa::io::read_regular_file(path, "file", 99), IoError);
  fs::remove_all(dir);
}

}  // namespace
