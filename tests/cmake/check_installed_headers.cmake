# ctest driver: the headers `cmake --install` puts under PREFIX/include are exactly those
# listed in LISTING (one path per line, relative to include/), so that moving code between
# files cannot add or drop a public header without the listing's diff saying so.
# -DPREFIX=<install prefix> -DLISTING=<tests/cmake/installed_headers.txt>
file(GLOB_RECURSE installed RELATIVE ${PREFIX}/include ${PREFIX}/include/*)
list(SORT installed)
file(STRINGS ${LISTING} recorded)
list(SORT recorded)
if(NOT installed STREQUAL recorded)
  set(added ${installed})
  list(REMOVE_ITEM added ${recorded})
  set(missing ${recorded})
  list(REMOVE_ITEM missing ${installed})
  string(REPLACE ";" " " added "${added}")
  string(REPLACE ";" " " missing "${missing}")
  message(FATAL_ERROR "the installed headers differ from ${LISTING}: "
                      "installed but not listed: [${added}]; listed but not installed: [${missing}]")
endif()
list(LENGTH installed n)
message(STATUS "${n} installed headers, as listed")
