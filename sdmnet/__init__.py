"""SDMNet: the self-supervised stereo network, its losses, training and evaluation. Never imports mitsuba."""
