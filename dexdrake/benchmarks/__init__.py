"""`dexdrake bench`'s measurements, one module each: inference latency (pure torch / numpy), lift-trial
throughput and the heuristic sampler's yield, the simulated hand against its datasheet, and the
depth-image-to-plan pipeline latency. Benchmarks print figures; tests never depend on them."""
