"""`prb gsv8-emulator`: a GSV-8 amplifier with a K3D40 sensor on a pseudo-terminal."""
from __future__ import annotations

import math
import time

import numpy as np

HELP = 'emulate a GSV-8 amplifier with a K3D40 sensor on a pseudo-terminal'


def add_arguments(p) -> None:
    """Add the verb's options to the parser p."""
    from prb_estimator.core.gsv8 import protocol as gsv8
    p.add_argument('--link', help='stable symlink to the pty slave (e.g. /tmp/gsv8)')
    p.add_argument('--path-file', help='write the port path into this file')
    p.add_argument('--rate', type=float, default=10.0,
                   help='frames/s (10 is the device default)')
    p.add_argument('--type', choices=sorted(gsv8.DATA_TYPE_BY_NAME), default='float32',
                   help='value type of the measurement frames')
    p.add_argument('--channels', type=int, default=8, help='channels sent (1..8)')
    p.add_argument('--checksum', action='store_true', help='CRC-16 on measurement frames')
    p.add_argument('--answer-changed', action='store_true',
                   help="answer successful writes with 0x01 ('OK, parameters changed')")
    p.add_argument('--force', type=float, nargs=3, default=(0.0, 0.0, 0.0),
                   metavar=('FX', 'FY', 'FZ'), help='force on the sensor, N')
    p.add_argument('--sine', type=float, default=0.0, metavar='HZ',
                   help='modulate the force with a sine of this frequency')
    p.add_argument('--calibration', type=float, nargs=9, metavar='C',
                   help='C, N per mV/V, row-major')
    p.add_argument('--noise', type=float, default=0.0, help='noise std, mV/V')
    p.add_argument('--duration', type=float, default=0.0,
                   help='stop after this many s (0 = until Ctrl-C)')


def main(args) -> int:
    """Run the emulator until Ctrl-C or --duration, then print what it sent."""
    from prb_estimator.core.gsv8 import protocol as gsv8
    from prb_estimator.core.gsv8.emulator import Gsv8Emulator
    emu = Gsv8Emulator(channels=args.channels, data_type=gsv8.DATA_TYPE_BY_NAME[args.type],
                       checksum=args.checksum, rate=args.rate, calibration=args.calibration,
                       noise_mvv=args.noise, link=args.link, path_file=args.path_file,
                       answer_changed=args.answer_changed)
    f0 = np.asarray(args.force, float)
    if args.sine > 0:
        cinv = np.linalg.inv(emu.calibration)
        fch = emu.force_channels

        def src(t):
            v = np.zeros(gsv8.MAX_CHANNELS)
            v[np.asarray(fch) - 1] = cinv @ (f0 * math.sin(2 * math.pi * args.sine * t))
            return v
        emu.mvv_source = src
    else:
        emu.set_forces(f0)
    emu.start()
    print(f'GSV-8 emulator on {emu.path} (pty {emu.slave_path}), {args.rate:g} Hz {args.type}'
          f'{" +CRC" if args.checksum else ""}, {args.channels} channels', flush=True)
    try:
        t_end = time.monotonic() + args.duration if args.duration > 0 else math.inf
        while time.monotonic() < t_end:
            time.sleep(min(0.5, max(0.0, t_end - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
        print(f'sent {emu.frames_sent} frames, dropped {emu.frames_dropped}; '
              f'requests {dict(emu.requests)}')
    return 0
