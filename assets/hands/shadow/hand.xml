<!-- The Shadow Hand of gymnasium-robotics 1.4.2 (envs/assets/hand: robot.xml, shared.xml,
     shared_asset.xml and the meshes of envs/assets/stls/hand, unchanged; LICENSE.md),
     as one model: the file godeform reads for the hand named shadow, and MuJoCo loads. -->
<mujoco model="shadow_hand">
    <compiler angle="radian" meshdir="stls"></compiler>
    <include file="shared.xml"></include>
    <asset>
        <include file="shared_asset.xml"></include>
    </asset>
    <worldbody>
        <include file="robot.xml"></include>
    </worldbody>
</mujoco>
