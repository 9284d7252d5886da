"""Error models: Gamma MLE on sufficient statistics, goodness of fit, comparison, bootstrap."""
