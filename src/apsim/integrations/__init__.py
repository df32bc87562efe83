"""Adapters from apsim's environments to other RL libraries' interfaces.

Each module here is the only place in apsim that imports its library, and nothing else in
apsim imports it: a user who wants that library imports the module himself, e.g.
``from apsim.integrations.sb3 import ApsimVecEnv`` (needs the ``sb3`` extra,
``pip install -e ".[sb3]"``). Importing this package imports nothing heavy.
"""
