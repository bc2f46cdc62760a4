"""Files: XDMF fields for ParaView, PNG pictures, JSON/CSV tables."""
