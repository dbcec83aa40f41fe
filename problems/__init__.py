"""Problem files shipped with uvms_opt (package data; see README.md in this folder)."""
