cmake_minimum_required(VERSION 3.21)
project(vehicle_sysid_msgs)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ElevatorCommand.msg"
  "msg/PitchDepth.msg"
  "msg/CoefficientEstimate.msg"
  "msg/Diagnosis.msg"
  DEPENDENCIES std_msgs builtin_interfaces)

# ROS 2 wheels from PyPI export the Python include path of the machine that built them
# (/opt/python/...). Point such non-existent paths at this interpreter's headers; on a
# regular ROS install every path exists and nothing changes.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module)
execute_process(COMMAND ${Python3_EXECUTABLE} -c "import sysconfig; print(sysconfig.get_paths()['purelib'])"
  OUTPUT_VARIABLE _site_packages OUTPUT_STRIP_TRAILING_WHITESPACE)
get_directory_property(_imported IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(_dirs)
    set(_fixed "")
    set(_changed FALSE)
    foreach(_dir IN LISTS _dirs)
      if(_dir MATCHES "^/opt/python/" AND NOT EXISTS "${_dir}")
        if(_dir MATCHES "/site-packages/(.*)$")
          list(APPEND _fixed "${_site_packages}/${CMAKE_MATCH_1}")
        else()
          list(APPEND _fixed ${Python3_INCLUDE_DIRS})
        endif()
        set(_changed TRUE)
      else()
        list(APPEND _fixed "${_dir}")
      endif()
    endforeach()
    if(_changed)
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
    endif()
  endif()
endforeach()
ament_package()
