from setuptools import find_packages, setup

package_name = "facecap_animator"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    package_data={package_name: ["data/*.yaml"]},
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="facecap maintainers",
    maintainer_email="maintainers@facecap.dev",
    description="facecap RBF face-mesh animation (paper section 5)",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "animator = facecap_animator.animator_node:main",
            "vmc_sender = facecap_animator.vmc_sender_node:main",
            "livelink_sender = facecap_animator.livelink_sender_node:main",
            "face_joints = facecap_animator.face_joints_node:main",
        ],
    },
)
