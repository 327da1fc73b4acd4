# rosdep keys umd_rpm needs that rosdistro's rosdep/python.yaml does not define (checked against
# ros/rosdistro master, 2026-08). Add this file as a rosdep source:
#   echo "yaml file://$PWD/rosdep/umd_rpm.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-umd-rpm.list
#   rosdep update
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
python3-foxglove-sdk-pip:
  debian:
    pip:
      packages: [foxglove-sdk]
  ubuntu:
    pip:
      packages: [foxglove-sdk]
