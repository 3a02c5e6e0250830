import os
import subprocess
import sys
from glob import glob

from setuptools import find_packages, setup
from setuptools.command.develop import develop
from setuptools.command.install import install

package_name = "vertex_suspension"


def _warm_up(lib_dir: str) -> None:
    """Build and cache the compiled (numba) kernels of the installed copy, so that the first
    replay or node start after a build runs at full speed (``vertex_suspension.ros.warmup``).
    VERTEX_SKIP_WARMUP=1 skips it; a failure only warns (the package then compiles on first use)."""
    if os.environ.get("VERTEX_SKIP_WARMUP") == "1":
        return
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([lib_dir, os.environ.get("PYTHONPATH", "")]))
    config = os.path.join(os.path.dirname(os.path.abspath(__file__)), "config", "vertex.yaml")
    r = subprocess.run([sys.executable, "-m", "vertex_suspension.ros.warmup", "--config", config],
                       cwd=lib_dir, env=env)
    if r.returncode != 0:
        print("vertex_suspension: warning: the compiled kernels were not cached at build time", file=sys.stderr)


class InstallAndWarmUp(install):
    def run(self):
        super().run()
        _warm_up(os.path.abspath(self.install_lib))


class DevelopAndWarmUp(develop):
    def run(self):
        super().run()
        _warm_up(os.path.abspath(os.path.dirname(__file__)))


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml", "README.md"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/bags", glob("bags/*.mcap") + glob("bags/*.yaml") + glob("bags/*.md")),
        # each sample bag is a rosbag2 directory (metadata.yaml + one .mcap)
        *[("share/" + package_name + "/" + d.rstrip("/"), glob(d + "*")) for d in sorted(glob("bags/*/"))],
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="VERTEX suspension team",
    maintainer_email="vertex-suspension@users.noreply.github.com",
    description="VERTEX suspension physics, estimation, replay and diagnosis",
    license="Apache-2.0",
    tests_require=["pytest"],
    cmdclass={"install": InstallAndWarmUp, "develop": DevelopAndWarmUp},
    entry_points={
        "console_scripts": [
            "vertex-suspension = vertex_suspension.cli:main",
            "vertex_suspension = vertex_suspension.cli:main",
            "suspension_node = vertex_suspension.ros.node:main",
            "vertex-suspension-node = vertex_suspension.ros.node:main",
            "leveling_example = vertex_suspension.ros.node:leveling_main",
        ],
    },
)
