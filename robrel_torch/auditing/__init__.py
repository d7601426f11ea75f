"""auditing: the audit pipeline and what is built on it (certificates, diagnosis, discretization, envelope)"""
