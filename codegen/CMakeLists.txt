# formlearn_sym embedded C (the same targets as codegen/Makefile).
#
# Host:        cmake -S codegen -B build && cmake --build build && ctest --test-dir build
#              (-DFL_GENERATED=<dir> builds another generation than ../generated;
#               the C equality tests need test vectors: ctest writes them with
#               python -m formlearn_sym.export.verify when a Python with formlearn_sym is
#               found, or pass -DFL_VECTORS=<file>; -DFL_SANITIZE=ON for ASan + UBSan)
# Cortex-M4F:  cmake -S codegen -B build-arm -DCMAKE_TOOLCHAIN_FILE=codegen/toolchain-arm-none-eabi.cmake
#              cmake --build build-arm    (prints arm-none-eabi-size of every image)
#
# Every C file: -std=c99 -Wall -Wextra -Werror -pedantic. CasADi-generated units add
# -Wno-unused-parameter (fixed ABI f(arg, res, iw, w, mem)); single-precision units add
# -Wdouble-promotion -Wfloat-conversion.
cmake_minimum_required(VERSION 3.13)
project(formlearn_fw C)

set(FL_GENERATED "${CMAKE_CURRENT_SOURCE_DIR}/../generated" CACHE PATH "directory of the generated C")
set(FL_VECTORS "" CACHE FILEPATH "test vectors for the C equality tests (optional)")
option(FL_SANITIZE "build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_C_FLAGS_RELEASE "-O2")

set(FL_WARN -Wall -Wextra -Werror -pedantic)
set(FL_GEN_WARN ${FL_WARN} -Wno-unused-parameter)
set(FL_F32_WARN -Wdouble-promotion -Wfloat-conversion)

if(FL_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

if(CMAKE_CROSSCOMPILING)
  # 32-bit indices and loop counters on the 32-bit core; one section per function so
  # the linker keeps only what an image calls; per-function stack use in *.su
  add_compile_definitions(casadi_int=int)
  add_compile_options(-ffunction-sections -fdata-sections -fstack-usage)
endif()

# ---------------------------------------------------------------- libraries
add_library(formlearn_fw STATIC ${FL_GENERATED}/fl_firmware.c)
target_compile_options(formlearn_fw PRIVATE ${FL_GEN_WARN})

add_library(formlearn_fw_f32 STATIC ${FL_GENERATED}/fl_firmware_f32.c)
target_compile_options(formlearn_fw_f32 PRIVATE ${FL_GEN_WARN} ${FL_F32_WARN})

foreach(lib formlearn_fw formlearn_fw_f32)
  target_include_directories(${lib} PUBLIC ${FL_GENERATED})
  target_link_libraries(${lib} PUBLIC m)
endforeach()

if(NOT CMAKE_CROSSCOMPILING)
  add_library(formlearn_blocks STATIC ${FL_GENERATED}/fl_blocks.c)
  target_compile_options(formlearn_blocks PRIVATE ${FL_GEN_WARN})
  target_include_directories(formlearn_blocks PUBLIC ${FL_GENERATED})
  target_link_libraries(formlearn_blocks PUBLIC m)

  add_library(fl_registry STATIC ${FL_GENERATED}/fl_registry.c)
  target_compile_options(fl_registry PRIVATE ${FL_WARN})
  target_link_libraries(fl_registry PUBLIC formlearn_fw formlearn_blocks)
  add_library(fl_registry_f32 STATIC ${FL_GENERATED}/fl_registry_f32.c)
  target_compile_options(fl_registry_f32 PRIVATE ${FL_WARN} ${FL_F32_WARN})
  target_link_libraries(fl_registry_f32 PUBLIC formlearn_fw_f32)

  # ---------------------------------------------------------------- host programs
  add_executable(example_agent example_agent.c)
  target_link_libraries(example_agent formlearn_fw formlearn_blocks)

  add_executable(test_functions test_functions.c)
  target_link_libraries(test_functions fl_registry)
  add_executable(test_functions_f32 test_functions.c)
  target_compile_definitions(test_functions_f32 PRIVATE FL_F32)
  target_link_libraries(test_functions_f32 fl_registry_f32)

  add_executable(bench_step bench_step.c)
  target_link_libraries(bench_step fl_registry)
  add_executable(bench_step_f32 bench_step.c)
  target_compile_definitions(bench_step_f32 PRIVATE FL_F32)
  target_link_libraries(bench_step_f32 fl_registry_f32)

  foreach(exe example_agent test_functions test_functions_f32 bench_step bench_step_f32)
    target_compile_options(${exe} PRIVATE ${FL_WARN})
  endforeach()

  enable_testing()
  add_test(NAME example_agent COMMAND example_agent)
  set(fl_vec "${FL_VECTORS}")
  if(NOT fl_vec)
    # no vectors given: write them from the generated folder's manifest before the tests
    find_package(Python3 COMPONENTS Interpreter)
    if(Python3_FOUND)
      execute_process(COMMAND ${Python3_EXECUTABLE} -c "import formlearn_sym"
                      RESULT_VARIABLE fl_py_rc OUTPUT_QUIET ERROR_QUIET)
    endif()
    if(Python3_FOUND AND fl_py_rc EQUAL 0)
      set(fl_vec "${CMAKE_CURRENT_BINARY_DIR}/vectors.bin")
      add_test(NAME write_vectors COMMAND ${Python3_EXECUTABLE} -m formlearn_sym.export.verify
               --generated ${FL_GENERATED} ${fl_vec})
      set_tests_properties(write_vectors PROPERTIES FIXTURES_SETUP fl_vectors)
    else()
      message(WARNING "no Python with formlearn_sym found and FL_VECTORS not set: ctest runs "
                      "only example_agent, not the C equality tests")
    endif()
  endif()
  if(fl_vec)
    add_test(NAME equality_double COMMAND test_functions ${fl_vec} 1e-12)
    add_test(NAME equality_single COMMAND test_functions_f32 ${fl_vec} 1e-5)
    if(NOT FL_VECTORS)
      set_tests_properties(equality_double equality_single PROPERTIES FIXTURES_REQUIRED fl_vectors)
    endif()
  endif()
else()
  # ---------------------------------------------------------------- Cortex-M4F images
  find_program(FL_ARM_SIZE arm-none-eabi-size REQUIRED)
  foreach(prec double single)
    foreach(mode learning experience)
      set(img arm_${prec}_${mode})
      add_executable(${img}.elf arm_main.c)
      target_compile_options(${img}.elf PRIVATE ${FL_WARN})
      target_link_options(${img}.elf PRIVATE --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections)
      if(prec STREQUAL "single")
        target_compile_definitions(${img}.elf PRIVATE FL_F32)
        target_compile_options(${img}.elf PRIVATE ${FL_F32_WARN})
        target_link_libraries(${img}.elf formlearn_fw_f32)
      else()
        target_link_libraries(${img}.elf formlearn_fw)
      endif()
      if(mode STREQUAL "experience")
        target_compile_definitions(${img}.elf PRIVATE FL_EXPERIENCE)
      endif()
      add_custom_command(TARGET ${img}.elf POST_BUILD COMMAND ${FL_ARM_SIZE} $<TARGET_FILE:${img}.elf>)
    endforeach()
  endforeach()
endif()
