from setuptools import find_packages, setup

package_name = 'qball_driver'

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
    description='Qball-X4 bridge: NatNet in, Gumstix setpoints out; simulator and emulators.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'qball_driver = qball_driver.driver_node:main',
            'sim = qball_driver.sim_node:main',
            'fake_motive = qball_driver.fake_motive:main',
            'fake_gumstix = qball_driver.fake_gumstix:main',
        ],
    },
)
