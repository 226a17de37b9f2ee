#pragma once
// What the CLI (`bfa viz`, `bfa demo`) and the Python module (`bfa.viz`) say when they are
// asked for a picture in a build without them (BFA_WITH_VIZ 0: BFA_VIZ=OFF, or libpng and
// Cairo not found when bfa was configured).

namespace bfa::cli {

inline constexpr const char* kNoPictures =
    "this bfa was built without the pictures (libpng and Cairo were not found when it was "
    "configured, or BFA_VIZ=OFF); install libpng-dev and libcairo2-dev and configure again";

}  // namespace bfa::cli
