"""The MuJoCo Monte-Carlo validator (optional extra ``sim``)."""
