"""Session-wide test settings.

DDS traffic stays on loopback and every test session gets its own random ROS domain id,
exported so that child processes started by tests inherit it.
"""
import os

import pytest

from dnc_mpc_ros.domain_id import local_ros_env

os.environ.update(local_ros_env())   # loopback discovery; the caller's domain id or a random one
os.environ.setdefault('MPLBACKEND', 'Agg')
# rclpy wheels skip field type checks by default: Float64(data=1) would serialize garbage.
os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')
# Terminal designs are cached on disk (the vehicle SDP takes seconds); keep the tests' cache
# inside this session, so every run starts cold and leaves nothing in the home directory.
if not os.environ.get('DNC_MPC_CACHE_DIR'):
    import tempfile
    os.environ['DNC_MPC_CACHE_DIR'] = tempfile.mkdtemp(prefix='dnc_mpc_cache_')


# The fixtures the controller tests share (test_controller_logic/_nodes/_processes.py); their
# imports wait until a test asks for them, so a session that needs no ROS imports none.
@pytest.fixture(scope='module')
def ctrl():
    """The vehicle controller (``controller_harness.design_controller``), once per module
    (about 10 s)."""
    from controller_harness import design_controller
    return design_controller()


@pytest.fixture
def ros():
    """An rclpy context with an executor for one test (``ros_helpers.RosHarness``), shut
    down after it."""
    from ros_helpers import RosHarness
    with RosHarness() as harness:
        yield harness


@pytest.fixture
def other():
    """A second rclpy context beside ``ros``: another participant, like another process on
    the domain."""
    from ros_helpers import RosHarness
    with RosHarness() as harness:
        yield harness


@pytest.fixture
def bus(ros, ctrl):
    """The simulator's side of the bus with the linear model published (latched)."""
    from controller_harness import Bus
    b = Bus(ros, ctrl)
    b.publish_linear_model()
    return b
