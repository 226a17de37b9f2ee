# Cross build for 64-bit ARM Linux (AArch64) on a Debian x86-64 machine, with Debian's
# cross compiler and the arm64 multiarch packages (scripts/install-deps.sh --aarch64):
#
#   cmake --preset aarch64 && cmake --build --preset aarch64 && ctest --preset aarch64
#
# or, without the preset: cmake -S . -B build/arm -DCMAKE_TOOLCHAIN_FILE=cmake/aarch64-linux-gnu.cmake
#
# Libraries come from the arm64 multiarch directories (/usr/lib/aarch64-linux-gnu, Debian
# packages NAME:arm64), headers from /usr/include (shared by the architectures), the C
# library and libstdc++ from the cross toolchain (/usr/aarch64-linux-gnu). ctest runs the
# test programs under qemu-user-static (CMAKE_CROSSCOMPILING_EMULATOR): the tests check
# answers, never speed, and an emulator's timings say nothing about an ARM CPU's.
#
# BFA_AARCH64_TRIPLE (default aarch64-linux-gnu) names another toolchain prefix, and
# BFA_AARCH64_EMULATOR another emulator (empty: none; the tests are then built, not run).
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)

if(NOT BFA_AARCH64_TRIPLE)
  set(BFA_AARCH64_TRIPLE aarch64-linux-gnu)
endif()
set(CMAKE_C_COMPILER ${BFA_AARCH64_TRIPLE}-gcc)
set(CMAKE_CXX_COMPILER ${BFA_AARCH64_TRIPLE}-g++)
set(CMAKE_LIBRARY_ARCHITECTURE ${BFA_AARCH64_TRIPLE})

# Never the build machine's own libraries: they would be found first for anything that
# has no arm64 package installed (libpng, Cairo, OpenBLAS), and fail at link time.
list(APPEND CMAKE_IGNORE_PATH /usr/lib/x86_64-linux-gnu /lib/x86_64-linux-gnu)
# pkg-config (Cairo) reads the arm64 packages' files only.
set(ENV{PKG_CONFIG_LIBDIR} "/usr/lib/${BFA_AARCH64_TRIPLE}/pkgconfig:/usr/share/pkgconfig")

# The emulator: -L gives it the cross toolchain's dynamic loader and C library. The CPU it
# emulates is qemu's default (every extension, the dot product among them) unless the
# environment's QEMU_CPU names another (tests/CMakeLists.txt runs some suites on a
# cortex-a72, which has no dot product).
if(NOT DEFINED BFA_AARCH64_EMULATOR)
  find_program(BFA_AARCH64_QEMU NAMES qemu-aarch64-static qemu-aarch64)
  if(BFA_AARCH64_QEMU)
    set(BFA_AARCH64_EMULATOR "${BFA_AARCH64_QEMU};-L;/usr/${BFA_AARCH64_TRIPLE}")
  endif()
endif()
if(BFA_AARCH64_EMULATOR)
  set(CMAKE_CROSSCOMPILING_EMULATOR "${BFA_AARCH64_EMULATOR}")
endif()
