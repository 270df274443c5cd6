<?xml version="1.0"?>
<!-- forbid: a palace courtyard - a hall on a stone terrace with red columns under
     glazed eaves; shadows and highlights.  Paper Table I: 1024x256, 30x40 light grid.  Z up. -->
<scene version="3.0.0">
    <default name="resx" value="1024"/>
    <default name="resy" value="256"/>
    <default name="spp" value="64"/>
    <default name="srbf_grid" value="30x40"/>
    <default name="srbf_pole" value="0,0,1"/>
    <!-- 2 = direct lighting (shadows, highlights); raise it (python -m pipeline render -D max_depth=8) for global illumination -->
    <default name="max_depth" value="2"/>

    <integrator type="path">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="78"/>
        <transform name="to_world">
            <lookat origin="0, -8.5, 1.9" target="0, 0, 1.55" up="0, 0, 1"/>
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

    <bsdf type="roughplastic" id="paving">
        <rgb name="diffuse_reflectance" value="0.50, 0.48, 0.44"/>
        <float name="alpha" value="0.4"/>
    </bsdf>
    <bsdf type="roughplastic" id="lacquer">
        <rgb name="diffuse_reflectance" value="0.55, 0.07, 0.05"/>
        <float name="alpha" value="0.12"/>
    </bsdf>
    <bsdf type="roughplastic" id="glaze">
        <rgb name="diffuse_reflectance" value="0.70, 0.50, 0.08"/>
        <float name="alpha" value="0.08"/>
    </bsdf>
    <bsdf type="diffuse" id="wall">
        <rgb name="reflectance" value="0.62, 0.22, 0.16"/>
    </bsdf>
    <bsdf type="diffuse" id="marble">
        <rgb name="reflectance" value="0.80, 0.79, 0.76"/>
    </bsdf>

    <!-- courtyard paving -->
    <shape type="rectangle">
        <transform name="to_world"><scale x="14" y="10"/></transform>
        <ref id="paving"/>
    </shape>
    <!-- terrace and steps -->
    <shape type="cube">
        <transform name="to_world"><scale x="3.6" y="1.6" z="0.2"/><translate z="0.2"/></transform>
        <ref id="marble"/>
    </shape>
    <shape type="cube">
        <transform name="to_world"><scale x="1.0" y="0.3" z="0.1"/><translate y="-1.9" z="0.1"/></transform>
        <ref id="marble"/>
    </shape>
    <!-- back wall of the hall -->
    <shape type="cube">
        <transform name="to_world"><scale x="3.0" y="0.15" z="1.0"/><translate y="0.6" z="1.4"/></transform>
        <ref id="wall"/>
    </shape>
    <!-- eight columns -->
    <shape type="cylinder"><float name="radius" value="0.12"/><point name="p0" value="-2.8,-0.9,0.4"/><point name="p1" value="-2.8,-0.9,2.4"/><ref id="lacquer"/></shape>
    <shape type="cylinder"><float name="radius" value="0.12"/><point name="p0" value="-2.0,-0.9,0.4"/><point name="p1" value="-2.0,-0.9,2.4"/><ref id="lacquer"/></shape>
    <shape type="cylinder"><float name="radius" value="0.12"/><point name="p0" value="-1.2,-0.9,0.4"/><point name="p1" value="-1.2,-0.9,2.4"/><ref id="lacquer"/></shape>
    <shape type="cylinder"><float name="radius" value="0.12"/><point name="p0" value="-0.4,-0.9,0.4"/><point name="p1" value="-0.4,-0.9,2.4"/><ref id="lacquer"/></shape>
    <shape type="cylinder"><float name="radius" value="0.12"/><point name="p0" value="0.4,-0.9,0.4"/><point name="p1" value="0.4,-0.9,2.4"/><ref id="lacquer"/></shape>
    <shape type="cylinder"><float name="radius" value="0.12"/><point name="p0" value="1.2,-0.9,0.4"/><point name="p1" value="1.2,-0.9,2.4"/><ref id="lacquer"/></shape>
    <shape type="cylinder"><float name="radius" value="0.12"/><point name="p0" value="2.0,-0.9,0.4"/><point name="p1" value="2.0,-0.9,2.4"/><ref id="lacquer"/></shape>
    <shape type="cylinder"><float name="radius" value="0.12"/><point name="p0" value="2.8,-0.9,0.4"/><point name="p1" value="2.8,-0.9,2.4"/><ref id="lacquer"/></shape>
    <!-- lintel beam under the eaves -->
    <shape type="cube">
        <transform name="to_world"><scale x="3.1" y="1.2" z="0.08"/><translate y="-0.15" z="2.45"/></transform>
        <ref id="lacquer"/>
    </shape>
    <!-- hipped roof with upturned eaves (pipeline/meshes.py) -->
    <shape type="ply">
        <string name="filename" value="meshes/roof.ply"/>
        <transform name="to_world"><translate y="-0.15" z="2.5"/></transform>
        <ref id="glaze"/>
    </shape>
    <!-- two bronze lions' plinths (spheres on cubes) in the courtyard -->
    <shape type="cube">
        <transform name="to_world"><scale value="0.25"/><translate x="-3.6" y="-2.6" z="0.25"/></transform>
        <ref id="marble"/>
    </shape>
    <shape type="sphere">
        <point name="center" value="-3.6,-2.6,0.75"/><float name="radius" value="0.25"/>
        <bsdf type="roughconductor"><string name="material" value="Cu"/><float name="alpha" value="0.15"/></bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world"><scale value="0.25"/><translate x="3.6" y="-2.6" z="0.25"/></transform>
        <ref id="marble"/>
    </shape>
    <shape type="sphere">
        <point name="center" value="3.6,-2.6,0.75"/><float name="radius" value="0.25"/>
        <bsdf type="roughconductor"><string name="material" value="Cu"/><float name="alpha" value="0.15"/></bsdf>
    </shape>
</scene>
