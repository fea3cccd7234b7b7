"""A fleet's security: the swarm's certificates, mutual-TLS configurations and access rules."""
