<?xml version="1.0"?>
<package format="2">
  <name>balero</name>
  <version>0.1.0</version>
  <description>Models of the balero project: a 7-DoF anthropomorphic arm, a cup, a string and a ball, from primitive shapes.</description>
  <maintainer email="balero@example.org">balero</maintainer>
  <license>BSD-3-Clause</license>
</package>
