"""
Pseudo-rigid-body shape and contact-force estimation for magnetic continuum manipulators.

The folders are the layers (docs/architecture.md): core (plain Python and numpy), ros (the nodes,
thin ROS 2 glue over the core, and the bag tools), lab (the simulated lab) and cli (the `prb`
tool); the top-level msg_adapters converts messages.
"""

__version__ = '0.1.0'
