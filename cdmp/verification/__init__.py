"""The verification layer: certificates that the generated motion respects the limits over an envelope."""

from .certify import Certificate, certify, largest_certified_envelope, smallest_certified_time_scale

__all__ = ["Certificate", "certify", "largest_certified_envelope", "smallest_certified_time_scale"]
