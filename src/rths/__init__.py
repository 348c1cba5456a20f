"""rths — real-time hybrid substructuring for system-level vibration testing.

Layers (data flows down): ``cli``/``report`` → ``study`` → ``rtloop`` → ``lab`` →
``transfer`` → ``analysis`` → ``signals`` → ``models`` → ``io``. See docs/architecture.md.
"""

__version__ = "0.1.0"
