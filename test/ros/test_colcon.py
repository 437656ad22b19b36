"""colcon build + the installed estimator_node, as `ros2 run` starts it (domain:
ROS_DOMAIN_ID, else 74).

The package source is copied into a temporary workspace, built with colcon
(colcon-core, colcon-ros, colcon-python-setup-py from requirements-dev.txt),
`install/setup.bash` is sourced and the installed
`install/flight_state_estimator/lib/flight_state_estimator/estimator_node` is
started with `--ros-args --params-file`; it must come up from the installed
copy, declare the file's values and stop cleanly on SIGINT.

The installed launch file is then evaluated (against the stand-ins of launch,
launch_ros and ament_index_python in test_packaging.py: this machine has neither
`ros2 launch` nor those packages), its share lookup resolved in the workspace's install
prefix, and the installed node started with the command line launch_ros would give it
(test_packaging.node_ros_args): the remaps, the installed default parameter file and
use_sim_time must take effect.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from node_harness import REPO, Driver, NodeProcess, module_domain, no_traceback, ros_env

DOMAIN = module_domain(74)
PKG = "flight_state_estimator"
SOURCES = ("package.xml", "setup.py", "setup.cfg", "resource", "config", "launch", PKG)

COLCON = Path(sys.executable).with_name("colcon")


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    if not COLCON.exists():
        pytest.skip("colcon is not installed in this environment (requirements-dev.txt)")
    ws = tmp_path_factory.mktemp("colcon_ws")
    src = ws / "src" / PKG
    src.mkdir(parents=True)
    for name in SOURCES:
        p = REPO / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(p, src / name)
    env = ros_env(DOMAIN)
    env["PATH"] = f"{COLCON.parent}:{env.get('PATH', '')}"
    r = subprocess.run([str(COLCON), "build", "--event-handlers", "console_direct-"],
                       cwd=ws, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return ws


def _sourced(ws: Path, command: str) -> list[str]:
    return ["bash", "-c", f"source {ws}/install/setup.bash && {command}"]


def test_colcon_build_installs_the_executable_and_share(workspace):
    ws = workspace
    exe = ws / "install" / PKG / "lib" / PKG / "estimator_node"
    assert exe.is_file()
    assert (ws / "install" / PKG / "share" / PKG / "package.xml").is_file()
    assert (ws / "install" / PKG / "share" / PKG / "config" / "estimator.yaml").is_file()
    launch = ws / "install" / PKG / "share" / PKG / "launch" / "estimator.launch.py"
    assert launch.is_file()
    assert launch.read_text() == (REPO / "launch" / "estimator.launch.py").read_text()
    assert (ws / "install" / PKG / "lib" / PKG / "flight-state-estimator").is_file()
    assert (ws / "install" / PKG / "share" / "ament_index" / "resource_index" / "packages"
            / PKG).is_file()
    site = list((ws / "install" / PKG / "lib").glob(f"python3*/site-packages/{PKG}"))
    assert site and (site[0] / "ros" / "node.py").is_file() and (site[0] / "core" / "estimator.py").is_file()
    r = subprocess.run(_sourced(ws, "echo $PYTHONPATH"), env=ros_env(DOMAIN),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    # setup.bash puts the installed package on the path (in this venv the editable
    # install of the source tree still comes first; on a ROS install it is the only one)
    assert str(site[0].parent) in r.stdout.split(":")[0] or str(site[0].parent) in r.stdout


def test_installed_node_runs_with_params_file(workspace, tmp_path):
    ws = workspace
    params = tmp_path / "aircraft.yaml"
    params.write_text(
        "flight_state_estimator:\n"
        "  ros__parameters:\n"
        "    world_frame: odom\n"
        "    gate_sigma: 3.5\n"
        "    noise:\n"
        "      V: 0.5\n"
        "    estimate:\n"
        "      scale_r: false\n"
    )
    share = ws / "install" / PKG / "share" / PKG / "config" / "estimator.yaml"
    exe = ws / "install" / PKG / "lib" / PKG / "estimator_node"
    cmd = _sourced(ws, f"exec {exe} --ros-args --params-file {share} --params-file {params}")
    node = NodeProcess(DOMAIN, cmd=cmd, env=ros_env(DOMAIN), cwd=ws)
    driver = Driver(DOMAIN, outputs=())
    try:
        assert node.wait_for_log("started", 60), node.output()
        assert driver.wait_for_node(timeout=30), node.output()
        got = driver.get_params(["world_frame", "gate_sigma", "noise.V", "estimate.scale_r",
                                 "filter", "noise.ax"])
        assert got == {"world_frame": "odom", "gate_sigma": 3.5, "noise.V": 0.5,
                       "estimate.scale_r": False, "filter": "ekf", "noise.ax": 0.05}
        rc = node.stop(signal.SIGINT, timeout=15)
        assert rc == 0, node.output()
        assert no_traceback(node.output()), node.output()
    finally:
        driver.close()
        node.kill()


def test_installed_node_runs_as_the_installed_launch_file_starts_it(workspace, tmp_path):
    from test_packaging import load_launch_description, node_ros_args

    ws = workspace
    share = ws / "install" / PKG / "share" / PKG
    ld, lookup = load_launch_description(share / "launch" / "estimator.launch.py",
                                         [ws / "install" / PKG])
    remaps = {"imu_topic": "/ins/imu", "air_data_topic": "/adc/air_data",
              "altitude_topic": "/adc/altitude", "attitude_topic": "/ins/attitude"}
    run = node_ros_args(ld, {**remaps, "use_sim_time": "true"}, tmp_path)
    assert lookup.calls == [PKG]
    assert run.param_files == [str(share / "config" / "estimator.yaml")]
    assert (run.package, run.executable) == (PKG, "estimator_node")
    exe = ws / "install" / PKG / "lib" / PKG / run.executable  # what ros2 launch finds
    cmd = _sourced(ws, f"exec {exe} --ros-args " + " ".join(run.ros_args))
    node = NodeProcess(DOMAIN, cmd=cmd, env=ros_env(DOMAIN), cwd=ws)
    driver = Driver(DOMAIN, outputs=())
    try:
        assert node.wait_for_log("started", 60), node.output()
        assert "inputs /ins/imu, /adc/air_data, /adc/altitude, /ins/attitude" in node.output(), (
            node.output())
        got = driver.get_params(["use_sim_time", "filter", "world_frame"])
        assert got == {"use_sim_time": True, "filter": "ekf", "world_frame": "map"}
        topics = dict(driver.node.get_subscriber_names_and_types_by_node(PKG, "/"))
        assert set(remaps.values()) <= set(topics), topics
        assert not {"/imu/data", "/air_data", "/altitude", "/attitude"} & set(topics)
        rc = node.stop(signal.SIGINT, timeout=15)
        assert rc == 0, node.output()
        assert no_traceback(node.output()), node.output()
    finally:
        driver.close()
        node.kill()
