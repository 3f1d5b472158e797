"""
Pseudo-rigid-body shape and contact-force estimation for magnetic continuum manipulators.

The folders are the layers: ``core`` (plain Python and numpy), ``ros`` (nodes and bags),
``lab`` (the simulated lab) and ``cli`` (the ``prb`` tool); ``msg_adapters`` beside this
package converts messages. See docs/architecture.md.
"""

__version__ = '0.1.0'
