"""Frames, quaternions and the named layouts of the vectors systems exchange."""
