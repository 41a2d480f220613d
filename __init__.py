"""Impostor Clouds: real-time particle clouds with hierarchical depth impostors."""
