"""Multi-class SVMs (OaO, OaA, modified OaA), their confidence, and the place-averaged rate."""
