"""The verification layer: certificates that the generated motion respects the limits over an envelope.

Modules (bottom to top): ``certificate`` (the result and its JSON), ``probe`` (the compiled
RK4 step plus norms), ``rollouts`` (batched rollouts, inter-sample bound), ``scenarios``
(nominal task, envelope cube), ``context`` (checked options, findings), ``statements``,
``exact`` (vertex proof), ``search`` (sampling and compass search), ``certifier``
(:func:`certify`), ``inverse`` (bisections); ``certify`` is the public face of them all.
"""

from .certify import (
                      LIMIT_NAMES,
                      VERDICTS_THAT_HOLD,
                      Certificate,
                      certify,
                      largest_certified_envelope,
                      probe_function,
                      scaled_envelope,
                      smallest_certified_time_scale,
)

__all__ = ["Certificate", "certify", "largest_certified_envelope", "smallest_certified_time_scale",
           "scaled_envelope", "probe_function", "LIMIT_NAMES", "VERDICTS_THAT_HOLD"]
