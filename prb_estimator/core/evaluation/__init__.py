"""
Evaluation of recorded runs, plain numpy: errors, sampling by time, latencies, coverage.

- :mod:`.sampling`: time series and their values at given times (latest, mean, by stamp).
- :mod:`.stats`: error statistics (MAE, RMS, bias, max).
- :mod:`.report`: the comparison of estimates against sensors and truth (:class:`Report`).
- :mod:`.output`: a report's table, JSON summary, CSV and plots.
- :mod:`.coverage`: whether the published force uncertainty covers the errors.
"""
