"""Analysis of a finished run: statistics (``stats``), the aggregate over seeds (``aggregate``),
the paper's claims (``claims``) and the typed results they produce (``results``)."""
