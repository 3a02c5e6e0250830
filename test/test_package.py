"""Package layout: colcon builds it, the install space is where ros2 run looks, and the core
never imports rclpy."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_package_xml_is_format_3_ament_python():
    tree = ET.parse(ROOT / "package.xml").getroot()
    assert tree.get("format") == "3"
    assert tree.findtext("name") == "vertex_suspension"
    assert tree.find("export/build_type").text == "ament_python"
    deps = {e.text for e in tree.findall("exec_depend")}
    assert {"rclpy", "sensor_msgs", "geometry_msgs", "diagnostic_msgs", "std_srvs"} <= deps


def test_core_does_not_import_rclpy():
    code = ("import sys; import vertex_suspension.model.params, vertex_suspension.model.kinematics, "
            "vertex_suspension.model.elements, vertex_suspension.model.dynamics, vertex_suspension.model.statics, "
            "vertex_suspension.tools.landmarks.compute, vertex_suspension.cli; "
            "assert 'rclpy' not in sys.modules, 'core imported rclpy'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


@pytest.mark.skipif(shutil.which("colcon") is None, reason="colcon not installed")
def test_colcon_install_space(tmp_path):
    src = tmp_path / "ws" / "src" / "vertex_suspension"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", "build", "install", "log", "__pycache__",
                                                             "*.egg-info", ".pytest_cache", "out"))
    ws = tmp_path / "ws"
    env = {k: v for k, v in os.environ.items() if not k.startswith("COLCON")}
    r = subprocess.run(["colcon", "build", "--base-paths", "src"], cwd=ws, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    prefix = ws / "install" / "vertex_suspension"
    exe = prefix / "lib" / "vertex_suspension" / "vertex_suspension"
    assert exe.is_file() and os.access(exe, os.X_OK)            # where `ros2 run` looks
    share = prefix / "share" / "vertex_suspension"
    assert (share / "package.xml").is_file()
    assert (share / "config" / "vertex.yaml").is_file()
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "vertex_suspension").is_file()
    site = next(prefix.glob("lib/python3*/site-packages"))
    # the build cached the compiled kernels of the installed copy (setup.py's install step)
    assert list((site / "vertex_suspension").rglob("*.nbi")), "no numba cache in the install space"
    run_env = dict(env, PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(prefix))
    out = subprocess.run([str(exe), "landmarks", "--json"], cwd=tmp_path, env=run_env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert '"crossover_deg"' in out.stdout
