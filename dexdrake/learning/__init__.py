"""Pure PyTorch + numpy learning core (BPS, networks, training, metrics); never imports pydrake."""
