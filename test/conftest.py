"""Shared pytest configuration: markers and a headless SDL for rendering."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


def pytest_configure(config):
    config.addinivalue_line("markers", "learning: trains a policy and checks that it learned")
    config.addinivalue_line("markers", "ros: runs real ROS 2 nodes over DDS")
