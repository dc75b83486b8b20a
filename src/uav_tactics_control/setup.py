from setuptools import find_packages, setup

package_name = 'uav_tactics_control'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='uav_tactics maintainers',
    maintainer_email='maintainers@uav-tactics.example.org',
    description='Decentralised formation and encirclement MPC for multi-UAV tactic switching.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'mpc_controller = uav_tactics_control.mpc_node:main',
        ],
    },
)
