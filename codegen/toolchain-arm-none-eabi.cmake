# CMake toolchain file: Cortex-M4F with hardware single-precision FPU, Debian's
# gcc-arm-none-eabi (apt-get install -y gcc-arm-none-eabi; its recommended
# libnewlib-arm-none-eabi provides the libc/libm the images link).
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)

set(CMAKE_C_COMPILER arm-none-eabi-gcc)
set(CMAKE_AR arm-none-eabi-ar)
set(CMAKE_RANLIB arm-none-eabi-ranlib)
# no OS: test the compiler by building a static library, not by linking a program
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)

set(FL_ARM_CPU "-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard")
set(CMAKE_C_FLAGS_INIT "${FL_ARM_CPU}")
set(CMAKE_EXE_LINKER_FLAGS_INIT "${FL_ARM_CPU}")

set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
