"""Tools that draw, record or render: learning curves, episode videos, contact sheets, planner galleries."""
