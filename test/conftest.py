import os

# Every DDS participant of the test suite stays on this machine; each test picks its own domain.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)

import pytest  # noqa: E402


@pytest.fixture
def graph():
    from rosgraph import Graph

    g = Graph()
    yield g
    g.close()
