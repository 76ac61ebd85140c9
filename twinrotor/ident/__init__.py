"""Identification of a rig's model from its logs, and replay of logs against a model.

- :mod:`twinrotor.ident.logs`: the logs (CSV, Parquet, MATLAB ``.mat``), checked;
- :mod:`twinrotor.ident.estimate`: grey-box output-error estimation of the derived model's
  parameters (multiple shooting, IPOPT), with standard errors and the identifiability check;
- :mod:`twinrotor.ident.excite`: an informative closed-loop experiment on the rig;
- :mod:`twinrotor.ident.replay`: the model run on a log's voltages (or references), and its fit.
"""
