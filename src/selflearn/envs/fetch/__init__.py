"""Object fetching (PGP's robot domains): domains ``fetch-known`` and ``fetch-unknown``.

Importing the package registers both domains (``DOMAINS.discover("selflearn.envs")`` imports it).
"""

from selflearn.envs.fetch import known, unknown  # noqa: F401  (register the domains)
