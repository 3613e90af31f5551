schema_version: 1
name: default
description: "The declared defaults of every parameter (isp_studio/isp/params.py)."
