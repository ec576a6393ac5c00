"""Scoring models on demos (log-likelihoods, k, AIC/BIC/mixed) and selecting among candidates."""
