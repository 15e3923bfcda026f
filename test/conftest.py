"""Session-wide test settings.

DDS traffic stays on loopback and every test session gets its own random ROS domain id,
exported so that child processes started by tests inherit it.
"""
import os
import random

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
if not os.environ.get('ROS_DOMAIN_ID'):
    os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 101))
os.environ.setdefault('MPLBACKEND', 'Agg')
