"""Learning task models: user-defined and GMM initial models, and the candidate corrections of ITMCD."""
