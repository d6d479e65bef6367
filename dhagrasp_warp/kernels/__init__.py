"""Warp kernels (signed distance, penetration, contact, Chamfer, ray casts); no torch here."""
