"""On-disk audit bundles (format ``robrel-bundle/1``): :func:`read_bundle`, :func:`write_bundle`."""

from .bundle import Bundle, bundle_digest, read_bundle, trajectory_id, write_bundle

__all__ = ["Bundle", "bundle_digest", "read_bundle", "trajectory_id", "write_bundle"]
