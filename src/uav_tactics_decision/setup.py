from setuptools import find_packages, setup

package_name = 'uav_tactics_decision'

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
    description='Fuzzy Q-learning tactic decision for multi-UAV tactic switching.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'tactic_decision = uav_tactics_decision.decision_node:main',
            'train_fql = uav_tactics_decision.train_fql:main',
        ],
    },
)
