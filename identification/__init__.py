"""identification: fitting and tuning on top of evjax's public API.

Fitting tire and vehicle parameters to logs (``evjax fit``) and tuning the
estimator's gains (``evjax tune``) with optax live here, apart from the
simulator: evjax never imports this package, and this package uses only
evjax's public names. The fitting code arrives with the issues that ask for
it; for now the package holds nothing but this description.
"""
