from setuptools import find_packages, setup

package_name = "facecap_geometry"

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
    description="facecap calibration, mirror reconstruction and head-motion removal (paper section 4)",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "reconstructor = facecap_geometry.reconstructor_node:main",
        ],
    },
)
