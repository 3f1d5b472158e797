"""
Evaluation of recorded runs and of simulated frames, plain numpy: errors, sampling, coverage.

- :mod:`.sampling`: time series and their values at given times (latest, mean, by stamp).
- :mod:`.stats`: error statistics (MAE, RMS, bias, max).
- :mod:`.report`: the comparison of estimates against sensors and truth (:class:`Report`).
- :mod:`.output`: a report's table, JSON summary, CSV and plots.
- :mod:`.coverage`: whether the published force uncertainty covers the errors.
- :mod:`.rod_frames`: lab-like frames from the reference rod (a truth the estimator does not
  know, what the lab measures of it) and an estimate's errors against them.
- :mod:`.validation_set`: the validation set of such frames and estimator variants measured on
  it by fixture count.
"""
