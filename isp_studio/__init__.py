"""isp-studio: Image Space Potential fields and a live tuning studio for their controllers."""

__version__ = "0.1.0"
