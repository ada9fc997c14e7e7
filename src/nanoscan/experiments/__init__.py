"""The paper pipeline behind ``nanoscan reproduce``."""
