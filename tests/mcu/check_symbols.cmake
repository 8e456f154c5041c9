# cmake -DNM=<nm> -DLIB=<archive or object> -DALLOWED=<regex> -P check_symbols.cmake
# or, to cross-compile first: -DCLANG=<clang> -DTARGET=<triple> -DSOURCE=<.c> -DOUT=<.o>.
# Fails if an undefined symbol of the object does not match ALLOWED, naming each one; malloc,
# calloc, realloc and free are named as heap calls.
if(CLANG)
  execute_process(
    COMMAND ${CLANG} --target=${TARGET} -ffreestanding -std=c99 -pedantic -Wall -Wextra
            -Wconversion -Wshadow -Werror -ffp-contract=off -Os -c ${SOURCE} -o ${OUT}
    RESULT_VARIABLE rc ERROR_VARIABLE err)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "${TARGET} build of ${SOURCE} failed:\n${err}")
  endif()
  set(LIB ${OUT})
endif()
execute_process(COMMAND ${NM} -u ${LIB} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "${NM} -u ${LIB} failed: ${err}")
endif()
string(REPLACE "\n" ";" lines "${out}")
set(bad "")
set(seen 0)
foreach(line ${lines})
  string(STRIP "${line}" line)
  if(line STREQUAL "" OR line MATCHES ":$")  # empty, or an archive member's header
    continue()
  endif()
  string(REGEX REPLACE "^U +" "" sym "${line}")
  math(EXPR seen "${seen} + 1")
  if(sym MATCHES "^(malloc|calloc|realloc|free)$")
    list(APPEND bad "${sym} (heap)")
  elseif(NOT sym MATCHES "${ALLOWED}")
    list(APPEND bad "${sym}")
  endif()
endforeach()
if(bad)
  message(FATAL_ERROR "${LIB}: undefined symbols outside ${ALLOWED}: ${bad}")
endif()
message(STATUS "${LIB}: ${seen} undefined symbols, all matching ${ALLOWED}")
