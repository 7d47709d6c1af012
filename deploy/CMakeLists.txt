# C++ flight-computer check of an exported ASTER policy (LibTorch).
# Configure against the libtorch that the torch wheel ships:
#   cmake -S deploy -B build/deploy -DCMAKE_PREFIX_PATH="$(python -c 'import torch; print(torch.utils.cmake_prefix_path)')"
cmake_minimum_required(VERSION 3.18)
project(aster_policy_check LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Torch REQUIRED)  # sets TORCH_LIBRARIES and TORCH_CXX_FLAGS (the wheel's C++ ABI)
set(CMAKE_CXX_FLAGS "${CMAKE_CXX_FLAGS} ${TORCH_CXX_FLAGS}")

add_executable(aster_policy_check main.cpp)
target_link_libraries(aster_policy_check PRIVATE "${TORCH_LIBRARIES}")
# Find libtorch's shared libraries next to the wheel at run time.
set_target_properties(aster_policy_check PROPERTIES BUILD_RPATH "${TORCH_INSTALL_PREFIX}/lib")
