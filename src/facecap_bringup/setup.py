from setuptools import find_packages, setup

package_name = "facecap_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    # the facecap label pages (HTML/JS/CSS served by label/http.py)
    package_data={"facecap_bringup.label": ["static/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="facecap maintainers",
    maintainer_email="maintainers@facecap.dev",
    description="facecap CLI, launcher, synthetic mirror rig, bag recorder/player, rerun viewer",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "facecap = facecap_bringup.cli:main",
            "recorder = facecap_bringup.recorder_node:main",
            "player = facecap_bringup.player_node:main",
            "viewer = facecap_bringup.viewer_node:main",
            "container = facecap_bringup.container:main",
        ],
    },
)
