"""Shared test setup: pygame's SDL drivers set to dummy before any test imports pygame, so human
render mode opens its window headless (a driver the user set stays)."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
