#!/usr/bin/env bash
# ROS-native path: colcon build (ament_python) into a temp dir and check what `ros2 run` would run.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
. "$repo/.venv/bin/activate"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
ws="$(mktemp -d)"
trap 'rm -rf "$ws"' EXIT
mkdir -p "$ws/src"
git -C "$repo" ls-files -z | (cd "$repo" && xargs -0 cp --parents -t "$ws/src" 2>/dev/null) || cp -r "$repo"/{drillsim_ros,config,resource,package.xml,setup.py,setup.cfg} "$ws/src/"
cd "$ws"
colcon build --base-paths src --event-handlers console_direct- > colcon.log 2>&1 || { cat colcon.log; exit 1; }
pfx="$ws/install/drillsim_ros"
test -f "$pfx/share/drillsim_ros/package.xml"
test -f "$pfx/share/drillsim_ros/config/paper_string.yaml"
test -f "$pfx/share/drillsim_ros/config/sim.yaml"
test -f "$pfx/share/drillsim_ros/config/scenarios/paper_rig.yaml"
test -f "$pfx/share/ament_index/resource_index/packages/drillsim_ros"
set +u; . "$ws/install/setup.bash"; set -u
for exe in sim replay sweep stability_map diagnose reproduce soft_torque ztorque evaluate analyze; do
  test -x "$pfx/lib/drillsim_ros/$exe" || { echo "missing executable $exe"; exit 1; }
  (cd /tmp && "$pfx/lib/drillsim_ros/$exe" --help > /dev/null) || { echo "$exe --help failed"; exit 1; }
done
# the installed package finds its config under share/ (not the source tree)
(cd /tmp && python -c "import drillsim_ros.model.config as c, sys; p = c.config_dir(); print(p); sys.exit('install' not in str(p))")
echo "colcon build OK: executables in install/drillsim_ros/lib/drillsim_ros, config in share/"
