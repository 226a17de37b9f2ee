#include "bfa/version.hpp"

namespace bfa {

/// The version the library was built as (may differ from the headers a caller includes).
const char* version() noexcept {
  return BFA_VERSION_STRING;
}

}  // namespace bfa
