"""The engines: the switched core (exact propagation, its C kernel), the averaged model,
and the event rules they share."""
