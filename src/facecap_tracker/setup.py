from setuptools import find_packages, setup

package_name = "facecap_tracker"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="facecap maintainers",
    maintainer_email="maintainers@facecap.dev",
    description="facecap frame sources and adaptive Kalman marker tracking (paper section 3)",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "frame_source = facecap_tracker.frame_source_node:main",
            "tracker = facecap_tracker.tracker_node:main",
        ],
    },
)
