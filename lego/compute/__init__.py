"""Pure compute beside lego.model and lego.data: the loss, the metrics, scoring, meshes and the identities (fingerprint)."""
