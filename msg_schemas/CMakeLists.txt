cmake_minimum_required(VERSION 3.16)
project(perception_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Detection.msg"
  "msg/DetectionArray.msg"
  "msg/Lane.msg"
  "msg/LaneArray.msg"
  "msg/DepthSegmentation.msg"
  "msg/ObjectDistance.msg"
  "msg/ObjectArray.msg"
  "msg/StageLatency.msg"
  "msg/Scene.msg"
  DEPENDENCIES std_msgs sensor_msgs geometry_msgs builtin_interfaces
)

# The PyPI wheels export __rosidl_generator_py targets whose include dirs point at
# the wheel builder's Python (/opt/python/...). Point every such imported target,
# direct or transitive, at this interpreter's Python and NumPy headers.
get_property(imported_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(target IN LISTS imported_targets)
  if(target MATCHES "__rosidl_generator_py$")
    set_target_properties(${target} PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
