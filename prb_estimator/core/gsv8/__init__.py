"""
Driver pieces for the ME-Meßsysteme GSV-8 amplifier (K3D40 force sensor).

Pure protocol, pyserial transport and a pseudo-terminal emulator.
"""
from prb_estimator.core.gsv8.protocol import (FLOAT32, INT16, INT24, MeasurementFrame,
                                              RequestFrame, ResponseFrame, StreamParser)

__all__ = ['FLOAT32', 'INT16', 'INT24', 'MeasurementFrame', 'RequestFrame', 'ResponseFrame',
           'StreamParser']
