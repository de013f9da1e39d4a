"""jaxsync: batch simulation of cooperative robot synchronization with estimated state feedback."""
__version__ = "0.1.0"
