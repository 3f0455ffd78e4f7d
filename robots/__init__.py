"""Robot descriptions bundled with hybridmp (installed as ``hybridmp.robots``)."""
