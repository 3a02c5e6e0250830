from glob import glob

from setuptools import find_packages, setup

package_name = "vertex_suspension"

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
