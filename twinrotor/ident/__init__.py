"""Identification of a rig's model from its logs, and replay of logs against a model.

- :mod:`twinrotor.ident.logs`: the logs (CSV, Parquet, MATLAB ``.mat``, read by the one reader
  :mod:`twinrotor.logfile`), checked;
- :mod:`twinrotor.ident.estimate`: grey-box output-error estimation of the derived model's
  parameters (multiple shooting, IPOPT; a delay per input), with Gauss-Newton and robust
  standard errors, held-out validation, the identifiability check and the checks of the result
  (bounds, correlations, closed loop);
- :mod:`twinrotor.ident.resid`: the residual tests (whiteness, independence of the inputs), the
  long-run covariance of the robust error bars, the feedback test;
- :mod:`twinrotor.ident.frf`: the empirical frequency response and the lag and delay from it;
- :mod:`twinrotor.ident.excite`: an informative closed-loop experiment within the voltage limits;
- :mod:`twinrotor.ident.replay`: the model run on a log's voltages (or references), and its fit;
- :mod:`twinrotor.ident.report`: the files of ``identify``.
"""
