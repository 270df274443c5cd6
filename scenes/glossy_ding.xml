<?xml version="1.0"?>
<!-- glossy_ding: ding with a much sharper specular lobe (paper §8.4).  Same geometry and camera. -->
<scene version="3.0.0">
    <default name="resx" value="512"/>
    <default name="resy" value="512"/>
    <default name="spp" value="64"/>
    <default name="srbf_grid" value="30x40"/>
    <default name="srbf_pole" value="0,0,1"/>
    <default name="bronze_alpha" value="0.04"/>
    <include filename="ding.xml"/>
</scene>
