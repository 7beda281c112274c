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


# The longest files first: `--dist loadfile` hands whole files out in collection order, and a long file that
# comes last keeps one worker busy while the other waits (make test: the Ray file ran alone for 6 minutes).
LONGEST_FIRST = ("test_ray_cluster.py", "test_load.py", "test_leaderboard.py", "test_launcher.py", "test_tuning.py",
                 "test_report.py", "test_faults.py", "test_driver_faults.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_FIRST)))  # stable: each file keeps its order
