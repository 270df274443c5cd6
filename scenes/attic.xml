<?xml version="1.0"?>
<!-- attic: a cut-away attic interior (open to the sky, so the light reaches in) with a
     hanging basket chair, a glazed vase and a polished sphere; highlights, and only
     short, soft-edged shadows (low walls, the light's penumbra from the box filter).
     Paper Table I: 1024x256, 15x20 light grid.  Z up. -->
<scene version="3.0.0">
    <default name="resx" value="1024"/>
    <default name="resy" value="256"/>
    <default name="spp" value="64"/>
    <default name="srbf_grid" value="15x20"/>
    <default name="srbf_pole" value="0,0,1"/>
    <!-- 2 = direct lighting (shadows, highlights); raise it (python -m pipeline render -D max_depth=8) for global illumination -->
    <default name="max_depth" value="2"/>

    <integrator type="path">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="70"/>
        <transform name="to_world">
            <lookat origin="0, -3.6, 1.35" target="0, 0, 0.8" up="0, 0, 1"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <bsdf type="roughplastic" id="boards">
        <rgb name="diffuse_reflectance" value="0.45, 0.30, 0.18"/>
        <float name="alpha" value="0.25"/>
    </bsdf>
    <bsdf type="diffuse" id="plaster">
        <rgb name="reflectance" value="0.75, 0.72, 0.66"/>
    </bsdf>
    <bsdf type="roughplastic" id="wicker">
        <rgb name="diffuse_reflectance" value="0.60, 0.45, 0.25"/>
        <float name="alpha" value="0.3"/>
    </bsdf>
    <bsdf type="plastic" id="glazed">
        <rgb name="diffuse_reflectance" value="0.10, 0.25, 0.55"/>
    </bsdf>

    <!-- floor -->
    <shape type="rectangle">
        <transform name="to_world"><scale x="5" y="3"/></transform>
        <ref id="boards"/>
    </shape>
    <!-- low back wall (knee wall) and side walls -->
    <shape type="cube">
        <transform name="to_world"><scale x="5" y="0.1" z="0.45"/><translate y="1.6" z="0.45"/></transform>
        <ref id="plaster"/>
    </shape>
    <!-- roof beams across the room -->
    <shape type="cube">
        <transform name="to_world"><scale x="4.5" y="0.08" z="0.08"/><translate y="0.4" z="2.2"/></transform>
        <ref id="boards"/>
    </shape>
    <!-- the hanging chair and its ropes -->
    <shape type="ply">
        <string name="filename" value="meshes/chair.ply"/>
        <transform name="to_world"><translate x="-0.9" y="0.3" z="0.95"/></transform>
        <ref id="wicker"/>
    </shape>
    <shape type="cylinder"><float name="radius" value="0.012"/><point name="p0" value="-1.25,0.3,0.95"/><point name="p1" value="-0.9,0.4,2.15"/><ref id="wicker"/></shape>
    <shape type="cylinder"><float name="radius" value="0.012"/><point name="p0" value="-0.55,0.3,0.95"/><point name="p1" value="-0.9,0.4,2.15"/><ref id="wicker"/></shape>
    <!-- a glazed vase on a low table -->
    <shape type="cube">
        <transform name="to_world"><scale x="0.5" y="0.35" z="0.2"/><translate x="1.1" y="0.5" z="0.2"/></transform>
        <ref id="boards"/>
    </shape>
    <shape type="ply">
        <string name="filename" value="meshes/vase.ply"/>
        <transform name="to_world"><translate x="1.2" y="0.5" z="0.4"/></transform>
        <ref id="glazed"/>
    </shape>
    <!-- a polished ball on the floor -->
    <shape type="sphere">
        <point name="center" value="0.2,-0.5,0.22"/><float name="radius" value="0.22"/>
        <bsdf type="roughconductor"><string name="material" value="Al"/><float name="alpha" value="0.1"/></bsdf>
    </shape>
</scene>
