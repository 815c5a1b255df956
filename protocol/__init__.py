"""Wire messages of the pihr protocol (issue: the haptic server)."""
