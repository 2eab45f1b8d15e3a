# vwserver, the authoritative world server, is built here once the world (sim/) and the
# protocol (schema/) it serves exist; see the project's open issues.
