# The one-definition check of the per-instruction-set kernel objects (src/kernels/): each
# may define only symbols of its own namespace (bfa::kernels::<set>), and none weak or
# unique ones, which the linker would merge with other objects' copies (so code built
# for AVX-512, or with the dot product, could run where the baseline was chosen).
# -DNM=<nm> -DOBJECTS=<list of objects>
set(checked 0)
foreach(obj IN LISTS OBJECTS)
  if(NOT obj MATCHES "kernels_(baseline|avx2|avx512|avx512vnni|avx512bf16|avx512emu|avx512xemu|neondot|neon)\\.cpp\\.o(bj)?$")
    continue()
  endif()
  set(isa ${CMAKE_MATCH_1})
  execute_process(COMMAND ${NM} -C --defined-only ${obj} OUTPUT_VARIABLE out RESULT_VARIABLE rc)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "${NM} failed on ${obj}")
  endif()
  string(REPLACE "\n" ";" lines "${out}")
  foreach(line IN LISTS lines)
    if(line MATCHES "^[0-9a-fA-F]* ([A-Za-z]) (.*)$")
      set(type ${CMAKE_MATCH_1})
      set(name "${CMAKE_MATCH_2}")
      if(type MATCHES "^[WwVvu]$")
        message(FATAL_ERROR "${obj}: weak/shared definition (${type}) ${name}")
      endif()
      # AddressSanitizer's ODR indicator of one of the object's own globals (a
      # __odr_asan.<mangled name> per exported symbol) names that symbol, so it is checked
      # as the symbol itself.
      string(LENGTH "${isa}" isa_length)
      if(name MATCHES "^__odr_asan\\._ZN3bfa7kernels${isa_length}${isa}[0-9]")
        continue()
      endif()
      if(type MATCHES "^[A-Z]$" AND NOT name MATCHES "^bfa::kernels::${isa}::")
        message(FATAL_ERROR "${obj}: global ${name} outside bfa::kernels::${isa}")
      endif()
    endif()
  endforeach()
  math(EXPR checked "${checked} + 1")
endforeach()
if(checked EQUAL 0)
  message(FATAL_ERROR "no kernel objects among: ${OBJECTS}")
endif()
message(STATUS "${checked} kernel objects: only their own symbols, none weak")
